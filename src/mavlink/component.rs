//! The unit as a MAVLink component: identity, the parameter and command services, message
//! intervals and event texts. PURE: messages and the time come in, messages and effects go out;
//! the caller owns the sockets, the filter and the parameter file.

use super::autopilot::{Feed, FeedConfig};
use super::dialect::sans::*;
use super::telemetry::{self, Context, Stream};
use crate::estimator::NavState;
use crate::measurement::{GpsFix, Sensor};
use crate::params::{index_of, registry, ParamError, Params};
use mavlink_core::types::CharArray;
use mavlink_core::MavHeader;
use std::collections::VecDeque;

/// Where a message goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dest {
    /// Every link.
    All,
    /// Back on the link a request came from.
    Link(usize),
}

/// What the caller must do after a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    /// Parameters changed (PARAM_SET): apply them to the filter, keep the changed ones in the
    /// parameter file.
    ParamsChanged,
    /// MAV_CMD_PREFLIGHT_STORAGE: forget every value set through MAVLink (the parameter file's),
    /// back to the config's and the defaults.
    ResetParams,
    /// MAV_CMD_PREFLIGHT_STORAGE: read the parameter file again.
    LoadParams,
    /// MAV_CMD_PREFLIGHT_STORAGE: write the parameter file now.
    SaveParams,
    /// MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: restart the filter.
    RestartFilter,
    /// MAV_CMD_PREFLIGHT_CALIBRATION: calibrate the gyros at rest.
    CalibrateGyros,
}

/// How the unit presents itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// On a vehicle, beside its autopilot: a component of the autopilot's system.
    Peripheral,
    /// Alone (bench, simulation, a ground station with no autopilot): poses as the vehicle, so
    /// that QGroundControl creates one.
    Standalone,
}

/// Default component id on a vehicle: MAV_COMP_ID_IMU.
pub const DEFAULT_PERIPHERAL_COMPID: u8 = 200;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    pub mode: Mode,
    pub system_id: u8,
    pub component_id: u8,
    /// The system id was configured: never latch another.
    pub system_id_fixed: bool,
}

impl Identity {
    pub fn standalone() -> Self {
        Identity {
            mode: Mode::Standalone,
            system_id: 1,
            component_id: 1,
            system_id_fixed: true,
        }
    }
    pub fn peripheral(system_id: Option<u8>, component_id: u8) -> Self {
        Identity {
            mode: Mode::Peripheral,
            system_id: system_id.unwrap_or(1),
            component_id,
            system_id_fixed: system_id.is_some(),
        }
    }
}

/// Time between two PARAM_VALUE of a list download: 100 a second fit a 57600 baud link.
const PARAM_STREAM_PERIOD_US: u64 = 10_000;

#[derive(Debug, Clone, Copy)]
struct Schedule {
    stream: Stream,
    /// Interval set by MAV_CMD_SET_MESSAGE_INTERVAL: `Some(-1)` off, `Some(us)`, `None` the
    /// rate parameter.
    override_us: Option<i64>,
    next_us: u64,
}

/// The component's state.
pub struct Component {
    pub id: Identity,
    pub params: Params,
    schedules: Vec<Schedule>,
    next_heartbeat_us: u64,
    param_queue: VecDeque<(u16, Dest)>,
    next_param_us: u64,
    /// Event texts waiting to go out.
    texts: VecDeque<(MavSeverity, String)>,
    /// The last event texts said, numbered from 1 (kept whether or not anyone heard them: the
    /// web page shows them, and a refused web write takes its error from here).
    pub recent_texts: VecDeque<(u64, MavSeverity, String)>,
    /// Event texts said since the start.
    pub texts_said: u64,
    /// Someone has spoken to us: until then event texts wait (a udpin link has nobody to send
    /// them to, and the warning about a corrupt parameter file must not be lost).
    heard_peer: bool,
    last_gps: Option<(GpsFix, f64)>,
    /// The live flags of the last tick, to tell when a sensor is lost or regained.
    last_live: Option<[bool; 5]>,
    sequence: u8,
    /// Autopilots heard: system id, first and last heartbeat, µs.
    autopilots: Vec<(u8, u64, u64)>,
    warned_several: bool,
    /// The external navigation fed to the autopilot of our system (peripheral mode).
    pub feed: Feed,
    /// When the autopilot of our system last sent a heartbeat, µs.
    autopilot_seen_us: Option<u64>,
    /// The autopilot of our system went silent for AUTOPILOT_TIMEOUT_US: when it is heard
    /// again, the feed's handshake starts over.
    autopilot_lost: bool,
    /// Messages for the autopilot made between ticks (GPS_INPUT of a raw fix).
    feed_queue: Vec<MavMessage>,
    /// When the state handed to `tick` was valid, on the unit's clock, µs (the caller knows);
    /// `None`: at the tick's time.
    pub state_valid_us: Option<u64>,
    /// Frames received on the links and dropped (undecodable, or a full queue), and sensor
    /// inputs' chunks dropped on a full queue, since the start; the caller counts them
    /// (SYS_STATUS `errors_comm`).
    pub received_dropped: u64,
}

/// An autopilot counts as present for this long after its last heartbeat, µs ...
const AUTOPILOT_TIMEOUT_US: u64 = 3_000_000;
/// ... and is joined once it has been the only one for this long, µs.
const AUTOPILOT_LATCH_US: u64 = 1_500_000;

fn param_id(name: &str) -> CharArray<16> {
    CharArray::from(name)
}

fn param_name(id: &CharArray<16>) -> String {
    let bytes: [u8; 16] = (*id).into();
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(16);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// Is a message with these targets for us (or for everyone)?
fn for_us(id: &Identity, target_system: u8, target_component: u8) -> bool {
    (target_system == 0 || target_system == id.system_id)
        && (target_component == 0 || target_component == id.component_id)
}

impl Component {
    pub fn new(id: Identity, params: Params) -> Self {
        Component {
            id,
            params,
            schedules: Stream::ALL
                .iter()
                .map(|&stream| Schedule {
                    stream,
                    override_us: None,
                    next_us: 0,
                })
                .collect(),
            next_heartbeat_us: 0,
            param_queue: VecDeque::new(),
            next_param_us: 0,
            texts: VecDeque::new(),
            recent_texts: VecDeque::new(),
            texts_said: 0,
            heard_peer: false,
            last_gps: None,
            last_live: None,
            sequence: 0,
            autopilots: Vec::new(),
            warned_several: false,
            feed: Feed::default(),
            autopilot_seen_us: None,
            autopilot_lost: false,
            feed_queue: Vec::new(),
            state_valid_us: None,
            received_dropped: 0,
        }
    }

    /// The header of the next message we send.
    pub fn next_header(&mut self) -> MavHeader {
        let h = MavHeader {
            system_id: self.id.system_id.into(),
            component_id: self.id.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        h
    }

    /// Queues an event text (STATUSTEXT).
    pub fn say(&mut self, severity: MavSeverity, text: impl Into<String>) {
        if self.texts.len() >= 20 {
            self.texts.pop_front();
        }
        let text = text.into();
        self.texts_said += 1;
        if self.recent_texts.len() >= 20 {
            self.recent_texts.pop_front();
        }
        self.recent_texts
            .push_back((self.texts_said, severity, text.clone()));
        self.texts.push_back((severity, text));
    }

    /// The newest raw GPS fix and its time on the measurement clock, s.
    pub fn last_gps(&self) -> Option<(GpsFix, f64)> {
        self.last_gps
    }

    /// A GPS fix as received at `t_s` of the measurement clock and `now_us` of the unit's: for
    /// GPS_RAW_INT, and raw for the autopilot (GPS_INPUT, the surface fix).
    pub fn note_gps(&mut self, fix: GpsFix, t_s: f64, now_us: u64) {
        self.last_gps = Some((fix, t_s));
        if self.feeding() {
            let cfg = FeedConfig::from_params(&self.params);
            let sysid = self.id.system_id;
            let msgs = self.feed.raw_fix(&cfg, sysid, &fix, t_s, now_us);
            self.feed_queue.extend(msgs);
        }
    }

    /// An autopilot of our system is there to be fed (peripheral mode only: standalone, the
    /// unit is the vehicle).
    fn feeding(&self) -> bool {
        self.id.mode == Mode::Peripheral && self.autopilot_seen_us.is_some()
    }

    /// Interval of a stream now, µs; `None` when it is off.
    pub fn interval_us(&self, stream: Stream) -> Option<u64> {
        let s = self.schedules.iter().find(|s| s.stream == stream)?;
        match s.override_us {
            Some(us) if us < 0 => None,
            Some(us) => Some(us as u64),
            None => {
                let hz = self.params.get(stream.rate_param());
                (hz > 0.0).then(|| (1e6 / hz).round() as u64)
            }
        }
    }

    fn param_value(&self, i: usize) -> MavMessage {
        let d = &registry()[i];
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: self.params.get_index(i).unwrap_or(d.default) as f32,
            param_count: registry().len() as u16,
            param_index: i as u16,
            param_id: param_id(d.name),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    fn param_error(
        &self,
        name: &str,
        index: i16,
        error: MavParamError,
        h: &MavHeader,
    ) -> MavMessage {
        MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
            param_index: index,
            target_system: h.system_id as u8,
            target_component: h.component_id,
            param_id: param_id(name),
            error,
        })
    }

    fn heartbeat(&self, nav: &NavState) -> MavMessage {
        let (mavtype, autopilot) = match self.id.mode {
            Mode::Standalone => (
                MavType::MAV_TYPE_SUBMARINE,
                MavAutopilot::MAV_AUTOPILOT_GENERIC,
            ),
            Mode::Peripheral => (MavType::MAV_TYPE_IMU, MavAutopilot::MAV_AUTOPILOT_INVALID),
        };
        let system_status = if nav.aligned {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_CALIBRATING
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype,
            autopilot,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status,
            mavlink_version: 3,
        })
    }

    fn autopilot_version(&self) -> MavMessage {
        let v = env!("CARGO_PKG_VERSION")
            .split('.')
            .map(|p| p.parse::<u32>().unwrap_or(0))
            .collect::<Vec<_>>();
        let sw = (v.first().copied().unwrap_or(0) << 24)
            | (v.get(1).copied().unwrap_or(0) << 16)
            | (v.get(2).copied().unwrap_or(0) << 8)
            | 255; // FIRMWARE_VERSION_TYPE_OFFICIAL
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
            flight_sw_version: sw,
            uid: 0x5341_4E53, // "SANS"
            ..Default::default()
        })
    }

    fn component_information_basic(&self, time_boot_ms: u32) -> MavMessage {
        MavMessage::COMPONENT_INFORMATION_BASIC(COMPONENT_INFORMATION_BASIC_DATA {
            capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
            time_boot_ms,
            vendor_name: CharArray::from("SANS"),
            model_name: CharArray::from("SANS navigation unit"),
            software_version: CharArray::from(env!("CARGO_PKG_VERSION")),
            ..Default::default()
        })
    }

    /// `command` is the raw id as received, echoed whether or not the dialect knows it.
    fn ack(&self, command: u16, result: MavResult, h: &MavHeader) -> MavMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            target_system: h.system_id as u8,
            target_component: h.component_id,
            ..Default::default()
        })
    }

    /// Sets a parameter from MAVLink; returns the reply and whether it changed.
    fn param_set(
        &mut self,
        name: &str,
        value: f32,
        kind: MavParamType,
        h: &MavHeader,
    ) -> (Vec<MavMessage>, bool) {
        let Some(i) = index_of(name) else {
            self.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                format!("PARAM_SET: unknown parameter {name}"),
            );
            return (
                vec![self.param_error(name, -1, MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST, h)],
                false,
            );
        };
        if kind != MavParamType::MAV_PARAM_TYPE_REAL32 {
            self.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                format!("PARAM_SET {name}: not REAL32, refused"),
            );
            return (vec![self.param_value(i)], false);
        }
        // The value travels as an f32: take the decimal it was typed as (0.1, not 0.100000001).
        let value_f64 = format!("{value}").parse::<f64>().unwrap_or(value as f64);
        match self.params.set(name, value_f64) {
            Ok(()) => (vec![self.param_value(i)], true),
            Err(e) => {
                let text = match e {
                    ParamError::OutOfRange { min, max, .. } => {
                        format!("{name} {value} out of [{min}, {max}]")
                    }
                    ParamError::NotFinite { .. } => format!("{name}: not a finite number"),
                    ParamError::NotInteger { .. } => format!("{name}: must be a whole number"),
                    other => other.to_string(),
                };
                self.say(MavSeverity::MAV_SEVERITY_WARNING, text);
                (vec![self.param_value(i)], false)
            }
        }
    }

    // GET_MESSAGE_INTERVAL and REQUEST_AUTOPILOT_CAPABILITIES are superseded upstream, but ground
    // stations still send them.
    #[allow(deprecated)]
    fn command(
        &mut self,
        command: u16,
        p: [f32; 7],
        asked: &Asked,
        out: &mut Vec<(Dest, MavMessage)>,
        effects: &mut Vec<Effect>,
    ) {
        let reply = Dest::Link(asked.link);
        let unsupported = Err(MavResult::MAV_RESULT_UNSUPPORTED);
        // An id the dialect lacks is answered like a known one we do not implement.
        let answer = match crate::mavlink::dialect::mav_cmd(command) {
            Some(MavCmd::MAV_CMD_REQUEST_MESSAGE) => self.request_message(p[0] as u32, asked),
            Some(MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) => {
                Ok(vec![self.autopilot_version()])
            }
            Some(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL) => self
                .set_message_interval(p[0] as u32, p[1])
                .map(|()| Vec::new()),
            Some(MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL) => {
                Ok(vec![self.message_interval(p[0] as u32)])
            }
            Some(MavCmd::MAV_CMD_PREFLIGHT_STORAGE) => self
                .preflight_storage(p[0] as i32, effects)
                .map(|()| Vec::new()),
            Some(MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) => match p[0] as i32 {
                0 => Ok(Vec::new()),
                1 => {
                    effects.push(Effect::RestartFilter);
                    Ok(Vec::new())
                }
                _ => unsupported,
            },
            Some(MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION) => {
                if p[0] == 1.0 && p[1..6].iter().all(|v| *v == 0.0) {
                    effects.push(Effect::CalibrateGyros);
                    Ok(Vec::new())
                } else {
                    unsupported
                }
            }
            _ => unsupported,
        };
        let (result, after) = match answer {
            Ok(after) => (MavResult::MAV_RESULT_ACCEPTED, after),
            Err(refused) => (refused, Vec::new()),
        };
        // The ack goes first, then what was asked for (the microservice's order).
        out.push((reply, self.ack(command, result, asked.header)));
        out.extend(after.into_iter().map(|m| (reply, m)));
    }

    /// MAV_CMD_REQUEST_MESSAGE: the message with id `id` now, or UNSUPPORTED for one we do not
    /// send.
    fn request_message(&self, id: u32, asked: &Asked) -> Result<Vec<MavMessage>, MavResult> {
        match id {
            148 => Ok(vec![self.autopilot_version()]),
            396 => Ok(vec![self.component_information_basic(asked.time_boot_ms)]),
            0 => Ok(vec![self.heartbeat(asked.nav)]),
            id => match Stream::from_message_id(id) {
                Some(stream) => {
                    let ctx = self.context(asked.time_boot_ms, asked.nav);
                    Ok(telemetry::messages(stream, &ctx))
                }
                None => Err(MavResult::MAV_RESULT_UNSUPPORTED),
            },
        }
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: stream message `id` every `us` microseconds (0: back to
    /// the parameter's rate; negative: stop), DENIED for a message we do not stream.
    fn set_message_interval(&mut self, id: u32, us: f32) -> Result<(), MavResult> {
        let known = self.schedules.iter().any(|s| s.stream.message_id() == id);
        if !(known && us.is_finite()) {
            return Err(MavResult::MAV_RESULT_DENIED);
        }
        for s in self
            .schedules
            .iter_mut()
            .filter(|s| s.stream.message_id() == id)
        {
            s.override_us = if us == 0.0 { None } else { Some(us as i64) };
            s.next_us = 0;
        }
        Ok(())
    }

    /// MESSAGE_INTERVAL for message `id`: its period in µs, -1 when stopped, 0 when we do not
    /// send it (the heartbeat's 1 s for id 0).
    fn message_interval(&self, id: u32) -> MavMessage {
        let interval_us = match Stream::from_message_id(id) {
            Some(s) => self.interval_us(s).map_or(-1, |us| us as i32),
            None if id == 0 => 1_000_000,
            None => 0,
        };
        MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us,
            message_id: id as u16,
        })
    }

    /// MAV_CMD_PREFLIGHT_STORAGE's parameter action: 0 load, 1 save, 2 reset to defaults.
    fn preflight_storage(
        &mut self,
        action: i32,
        effects: &mut Vec<Effect>,
    ) -> Result<(), MavResult> {
        match action {
            0 => effects.push(Effect::LoadParams),
            1 => effects.push(Effect::SaveParams),
            2 => {
                effects.push(Effect::ResetParams);
                self.say(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    "parameters reset: saved values cleared",
                );
            }
            _ => return Err(MavResult::MAV_RESULT_UNSUPPORTED),
        }
        Ok(())
    }

    /// An autopilot's heartbeat: join its system when it has been the only autopilot heard for
    /// a while (mavlink.md); with several, stay and say so once.
    fn heard_autopilot(&mut self, system_id: u8, now_us: u64) {
        self.autopilots
            .retain(|a| now_us.saturating_sub(a.2) < AUTOPILOT_TIMEOUT_US);
        match self.autopilots.iter_mut().find(|a| a.0 == system_id) {
            Some(a) => a.2 = now_us,
            None => self.autopilots.push((system_id, now_us, now_us)),
        }
        match self.autopilots.as_slice() {
            [(id, first, _)]
                if *id != self.id.system_id && now_us - first >= AUTOPILOT_LATCH_US =>
            {
                self.id.system_id = *id;
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    format!("joined system {id}"),
                );
            }
            [_, _, ..] if !self.warned_several => {
                self.warned_several = true;
                self.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "several autopilots heard: set --sysid",
                );
            }
            _ => {}
        }
    }

    fn is_our_autopilot(&self, h: &MavHeader) -> bool {
        self.id.mode == Mode::Peripheral
            && h.component_id == 1
            && h.system_id == u32::from(self.id.system_id)
    }

    fn context<'a>(&'a self, time_boot_ms: u32, nav: &'a NavState) -> Context<'a> {
        Context {
            time_boot_ms,
            nav,
            last_gps: self.last_gps.as_ref().map(|(f, t)| (f, nav.t_s - t)),
            received_dropped: self.received_dropped,
        }
    }

    /// Handles one incoming message from `link` at `now_us` (the unit's clock).
    pub fn handle(
        &mut self,
        h: &MavHeader,
        msg: &MavMessage,
        link: usize,
        now_us: u64,
        nav: &NavState,
    ) -> (Vec<(Dest, MavMessage)>, Vec<Effect>) {
        let mut out = Vec::new();
        let mut effects = Vec::new();
        let reply = Dest::Link(link);
        let asked = Asked {
            header: h,
            link,
            time_boot_ms: (now_us / 1000) as u32,
            nav,
        };
        self.heard_peer = true;
        if let MavMessage::HEARTBEAT(hb) = msg {
            self.watch_our_autopilot(h, hb, now_us);
        }
        match msg {
            MavMessage::HEARTBEAT(hb) if self.latches_system_id(h, hb) => {
                self.heard_autopilot(h.system_id as u8, now_us);
            }
            MavMessage::PARAM_REQUEST_LIST(r)
                if for_us(&self.id, r.target_system, r.target_component) =>
            {
                self.queue_all_params(reply);
            }
            MavMessage::PARAM_REQUEST_READ(r)
                if for_us(&self.id, r.target_system, r.target_component) =>
            {
                out.push((reply, self.param_read(r, h)));
            }
            MavMessage::PARAM_SET(s) if for_us(&self.id, s.target_system, s.target_component) => {
                self.param_set_message(s, reply, &asked, &mut out, &mut effects);
            }
            MavMessage::COMMAND_LONG(c)
                if for_us(&self.id, c.target_system, c.target_component) =>
            {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                self.command(c.command, p, &asked, &mut out, &mut effects);
            }
            MavMessage::COMMAND_INT(c) if for_us(&self.id, c.target_system, c.target_component) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                self.command(c.command, p, &asked, &mut out, &mut effects);
            }
            MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                out.push((reply, self.timesync_reply(t, h, now_us)));
            }
            MavMessage::GPS_GLOBAL_ORIGIN(_) | MavMessage::TIMESYNC(_)
                if self.is_our_autopilot(h) =>
            {
                let mut texts = Vec::new();
                self.feed.handle(msg, now_us, &mut texts);
                for (sev, t) in texts {
                    self.say(sev, t);
                }
            }
            MavMessage::MISSION_REQUEST_LIST(r)
                if for_us(&self.id, r.target_system, r.target_component) =>
            {
                out.push((reply, empty_mission(r.mission_type, h)));
            }
            MavMessage::MISSION_COUNT(r)
                if for_us(&self.id, r.target_system, r.target_component) =>
            {
                out.push((reply, mission_refused(r.mission_type, h)));
            }
            _ => {}
        }
        (out, effects)
    }

    /// A heartbeat from the autopilot we feed: note it alive, and after it was lost (a link
    /// restored, or an autopilot back from a reboot) read its origin and clock again, as they
    /// may not be what they were.
    fn watch_our_autopilot(&mut self, h: &MavHeader, hb: &HEARTBEAT_DATA, now_us: u64) {
        if self.is_our_autopilot(h) && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID {
            self.autopilot_seen_us = Some(now_us);
            if std::mem::take(&mut self.autopilot_lost) {
                self.feed.restart_handshake();
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "autopilot back: reading its origin again",
                );
            }
        }
    }

    /// Whether this heartbeat is an autopilot's whose system id we may latch: the system of the
    /// autopilot we sit beside, once it is the only one.
    fn latches_system_id(&self, h: &MavHeader, hb: &HEARTBEAT_DATA) -> bool {
        self.id.mode == Mode::Peripheral
            && !self.id.system_id_fixed
            && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
            && hb.mavtype != MavType::MAV_TYPE_GCS
            && h.component_id == 1
            && h.system_id <= 255
    }

    /// PARAM_REQUEST_LIST: the whole list to `reply`, from the start (a download asked again
    /// restarts).
    fn queue_all_params(&mut self, reply: Dest) {
        self.param_queue.retain(|(_, d)| *d != reply);
        for i in 0..registry().len() {
            self.param_queue.push_back((i as u16, reply));
        }
    }

    /// PARAM_REQUEST_READ: the parameter by index (when not negative) or by name, or the
    /// DOES_NOT_EXIST error.
    fn param_read(&self, r: &PARAM_REQUEST_READ_DATA, h: &MavHeader) -> MavMessage {
        let name = param_name(&r.param_id);
        let i = if r.param_index >= 0 {
            Some(r.param_index as usize).filter(|i| *i < registry().len())
        } else {
            index_of(&name)
        };
        match i {
            Some(i) => self.param_value(i),
            None => self.param_error(
                &name,
                r.param_index,
                MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
                h,
            ),
        }
    }

    /// PARAM_SET: the new value to every component on every link (as autopilots broadcast it),
    /// or the refusal to the asker alone.
    fn param_set_message(
        &mut self,
        s: &PARAM_SET_DATA,
        reply: Dest,
        asked: &Asked,
        out: &mut Vec<(Dest, MavMessage)>,
        effects: &mut Vec<Effect>,
    ) {
        let name = param_name(&s.param_id);
        let (replies, changed) = self.param_set(&name, s.param_value, s.param_type, asked.header);
        let dest = if changed { Dest::All } else { reply };
        out.extend(replies.into_iter().map(|m| (dest, m)));
        if changed {
            effects.push(Effect::ParamsChanged);
        }
    }

    /// The answer to a TIMESYNC request, on the clock `time_usec` is sent in, so an autopilot
    /// that converts with this exchange converts those correctly.
    fn timesync_reply(&self, t: &TIMESYNC_DATA, h: &MavHeader, now_us: u64) -> MavMessage {
        MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: (self.feed.autopilot_time_us(now_us) * 1000) as i64,
            ts1: t.ts1,
            target_system: h.system_id as u8,
            target_component: h.component_id,
        })
    }

    /// What is due at `now_us`: heartbeat, telemetry, the next parameters of a download, event
    /// texts.
    pub fn tick(&mut self, now_us: u64, nav: &NavState) -> Vec<(Dest, MavMessage)> {
        let mut out = Vec::new();
        if now_us >= self.next_heartbeat_us {
            out.push((Dest::All, self.heartbeat(nav)));
            self.next_heartbeat_us = now_us + 1_000_000;
        }
        self.events(nav);
        self.send_texts(&mut out);
        let due = self.due_streams(now_us);
        let ctx = self.context((now_us / 1000) as u32, nav);
        for stream in due {
            for m in telemetry::messages(stream, &ctx) {
                out.push((Dest::All, m));
            }
        }
        self.watch_autopilot_timeout(now_us);
        if self.feeding() {
            self.feed_tick(now_us, nav, &mut out);
        } else {
            self.feed_queue.clear();
        }
        self.send_params(now_us, &mut out);
        out
    }

    /// The queued event texts as STATUSTEXTs, once a peer has been heard (before, no one
    /// would read them).
    fn send_texts(&mut self, out: &mut Vec<(Dest, MavMessage)>) {
        while self.heard_peer {
            let Some((severity, text)) = self.texts.pop_front() else {
                break;
            };
            // STATUSTEXT holds 50 bytes; cut on a character boundary (names come from peers).
            let mut t = text;
            while t.len() > 50 {
                t.pop();
            }
            out.push((
                Dest::All,
                MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    severity,
                    text: CharArray::from(t.as_str()),
                    ..Default::default()
                }),
            ));
        }
    }

    /// The streams due at `now_us`, each rescheduled one period on.
    fn due_streams(&mut self, now_us: u64) -> Vec<Stream> {
        let mut due = Vec::new();
        for i in 0..self.schedules.len() {
            let stream = self.schedules[i].stream;
            let Some(period) = self.interval_us(stream) else {
                continue;
            };
            if now_us < self.schedules[i].next_us {
                continue;
            }
            // Catch up at most one period: a stalled loop sends one message, not a burst.
            let next = self.schedules[i].next_us + period;
            self.schedules[i].next_us = if next <= now_us {
                now_us + period
            } else {
                next
            };
            due.push(stream);
        }
        due
    }

    /// The autopilot silent past the timeout: forget it, and as a peripheral say it is lost.
    fn watch_autopilot_timeout(&mut self, now_us: u64) {
        if self
            .autopilot_seen_us
            .is_some_and(|t| now_us.saturating_sub(t) > AUTOPILOT_TIMEOUT_US)
        {
            self.autopilot_seen_us = None;
            if self.id.mode == Mode::Peripheral {
                self.autopilot_lost = true;
                self.say(MavSeverity::MAV_SEVERITY_WARNING, "autopilot lost");
            }
        }
    }

    /// The autopilot feed's messages due at `now_us`, then those queued for it.
    fn feed_tick(&mut self, now_us: u64, nav: &NavState, out: &mut Vec<(Dest, MavMessage)>) {
        let cfg = FeedConfig::from_params(&self.params);
        let mut texts = Vec::new();
        let valid_us = self.state_valid_us.unwrap_or(now_us).min(now_us);
        let sysid = self.id.system_id;
        for m in self
            .feed
            .tick(&cfg, sysid, now_us, valid_us, nav, &mut texts)
        {
            out.push((Dest::All, m));
        }
        out.extend(self.feed_queue.drain(..).map(|m| (Dest::All, m)));
        for (sev, t) in texts {
            self.say(sev, t);
        }
    }

    /// The next parameters of a download, one per period (catching up at most one period).
    fn send_params(&mut self, now_us: u64, out: &mut Vec<(Dest, MavMessage)>) {
        while now_us >= self.next_param_us {
            let Some((i, dest)) = self.param_queue.pop_front() else {
                break;
            };
            out.push((dest, self.param_value(i as usize)));
            self.next_param_us = self
                .next_param_us
                .max(now_us.saturating_sub(PARAM_STREAM_PERIOD_US))
                + PARAM_STREAM_PERIOD_US;
        }
    }

    /// Event texts for sensors lost and regained.
    fn events(&mut self, nav: &NavState) {
        let live = nav.live;
        if let Some(before) = self.last_live {
            for s in Sensor::ALL {
                let (was, is) = (before[s as usize], live[s as usize]);
                if was && !is {
                    let sev = if s == Sensor::Gps {
                        MavSeverity::MAV_SEVERITY_INFO
                    } else {
                        MavSeverity::MAV_SEVERITY_WARNING
                    };
                    let what = if s == Sensor::Gps {
                        "GPS lost".to_string()
                    } else {
                        format!("{} timed out", s.name())
                    };
                    self.say(sev, what);
                } else if !was && is {
                    let what = if s == Sensor::Gps {
                        "GPS regained".to_string()
                    } else {
                        format!("{} back", s.name())
                    };
                    self.say(MavSeverity::MAV_SEVERITY_INFO, what);
                }
            }
        }
        self.last_live = Some(live);
    }
}

/// Who asked, and when: what a command's answer depends on besides its parameters.
struct Asked<'a> {
    header: &'a MavHeader,
    link: usize,
    time_boot_ms: u32,
    nav: &'a NavState,
}

/// No missions here: an empty MISSION_COUNT completes a ground station's download at once.
fn empty_mission(mission_type: MavMissionType, h: &MavHeader) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 0,
        target_system: h.system_id as u8,
        target_component: h.component_id,
        mission_type,
        ..Default::default()
    })
}

/// A mission upload refused: MISSION_ACK with UNSUPPORTED.
fn mission_refused(mission_type: MavMissionType, h: &MavHeader) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: h.system_id as u8,
        target_component: h.component_id,
        mavtype: MavMissionResult::MAV_MISSION_UNSUPPORTED,
        mission_type,
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn autopilot_heartbeat(system_id: u32) -> (MavHeader, MavMessage) {
        (
            MavHeader {
                system_id,
                component_id: 1,
                sequence: 0,
            },
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_SUBMARINE,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }),
        )
    }

    fn nav() -> NavState {
        use crate::estimator::Estimator;
        crate::estimator::ComplementaryFilter::new(Default::default()).state()
    }

    #[test]
    fn a_peripheral_joins_the_only_autopilot_and_not_one_of_two() {
        let mut c = Component::new(Identity::peripheral(None, 200), Params::default());
        let (h, m) = autopilot_heartbeat(7);
        c.handle(&h, &m, 0, 0, &nav());
        assert_eq!(c.id.system_id, 1, "one heartbeat is not yet enough");
        c.handle(&h, &m, 0, 2_000_000, &nav());
        assert_eq!(c.id.system_id, 7);

        let mut d = Component::new(Identity::peripheral(None, 200), Params::default());
        for t in 0..5u64 {
            for id in [7, 9] {
                let (h, m) = autopilot_heartbeat(id);
                d.handle(&h, &m, 0, t * 1_000_000, &nav());
            }
        }
        assert_eq!(d.id.system_id, 1, "two autopilots: stay put");
        assert!(d
            .texts
            .iter()
            .any(|(_, t)| t.contains("several autopilots")));

        let mut fixed = Component::new(Identity::peripheral(Some(3), 200), Params::default());
        for t in 0..5u64 {
            let (h, m) = autopilot_heartbeat(7);
            fixed.handle(&h, &m, 0, t * 1_000_000, &nav());
        }
        assert_eq!(fixed.id.system_id, 3, "a configured system id is kept");
    }

    #[test]
    fn an_autopilot_heard_again_after_the_timeout_starts_the_feeds_handshake_over() {
        let mut c = Component::new(Identity::peripheral(Some(7), 200), Params::default());
        let (h, m) = autopilot_heartbeat(7);
        for t in 0..3u64 {
            c.handle(&h, &m, 0, t * 1_000_000, &nav());
            c.tick(t * 1_000_000, &nav());
        }
        assert_eq!(c.feed.reset_counter, 0);
        // Silent 5 s (a link cut): lost once, then heard again.
        for t in 3..8u64 {
            c.tick(t * 1_000_000, &nav());
        }
        assert!(c.autopilot_lost && !c.feeding());
        assert_eq!(c.feed.reset_counter, 0, "nothing changes until it is back");
        c.handle(&h, &m, 0, 8_000_000, &nav());
        assert!(!c.autopilot_lost && c.feeding());
        assert_eq!(c.feed.reset_counter, 1);
        assert_eq!(
            c.feed.origin,
            super::super::autopilot::Origin::Asking { requests: 0 }
        );
        // Its next heartbeats are nothing new.
        c.handle(&h, &m, 0, 9_000_000, &nav());
        assert_eq!(c.feed.reset_counter, 1);
    }

    #[test]
    fn every_command_for_us_is_acked_with_its_raw_id() {
        let mut c = Component::new(Identity::peripheral(Some(1), 200), Params::default());
        let gcs = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        for (command, target_component, result) in [
            (42428, 200, Some(MavResult::MAV_RESULT_UNSUPPORTED)),
            (31999, 0, Some(MavResult::MAV_RESULT_UNSUPPORTED)),
            (
                MavCmd::MAV_CMD_NAV_WAYPOINT as u16,
                200,
                Some(MavResult::MAV_RESULT_UNSUPPORTED),
            ),
            (
                MavCmd::MAV_CMD_REQUEST_MESSAGE as u16,
                200,
                Some(MavResult::MAV_RESULT_ACCEPTED),
            ),
            (42428, 201, None), // another component's
        ] {
            let long = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                target_system: 1,
                target_component,
                command,
                param1: 148.0,
                ..Default::default()
            });
            let int = MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                target_system: 1,
                target_component,
                command,
                frame: 200, // no MAV_FRAME either
                param1: 148.0,
                ..Default::default()
            });
            for m in [long, int] {
                let (out, _) = c.handle(&gcs, &m, 0, 1_000_000, &nav());
                let acks: Vec<_> = out
                    .iter()
                    .filter_map(|(_, m)| match m {
                        MavMessage::COMMAND_ACK(a) => Some(a),
                        _ => None,
                    })
                    .collect();
                match result {
                    None => assert!(acks.is_empty(), "{command}"),
                    Some(r) => {
                        assert_eq!(acks.len(), 1, "{command}");
                        assert_eq!((acks[0].command, acks[0].result), (command, r));
                        assert_eq!(
                            (acks[0].target_system, acks[0].target_component),
                            (255, 190)
                        );
                    }
                }
            }
        }
    }
}
