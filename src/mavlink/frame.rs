//! MAVLink framing without a socket: bytes in, messages out, and back.
//!
//! One [`Framer`] per byte stream (serial, TCP); a fresh one per UDP datagram, so that a
//! truncated or corrupted frame in one datagram can never hold up the next. Garbage before a
//! frame and frames with a bad checksum are skipped and counted; frames of messages the
//! dialect does not have are skipped whole and counted apart.

use super::dialect::sans::MavMessage;
use mavlink_core::error::ParserError;
use mavlink_core::{MavHeader, MavlinkReader, MavlinkVersion, Message};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
const IFLAG_SIGNED: u8 = 0x01;

/// Reassembles frames from a byte stream.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
    /// Bytes skipped because they were not part of a valid frame.
    pub skipped_bytes: u64,
    /// Frames that had the right shape but a bad checksum.
    pub bad_frames: u64,
    /// Whole frames of messages this dialect does not have (an autopilot's own: ArduPilot's
    /// AHRS, SIM_STATE, MEMINFO...), skipped whole: their checksum cannot be checked without
    /// the message's CRC_EXTRA, and they are not damage.
    pub unknown_frames: u64,
    /// Whole frames (checksum right) dropped because a field holds a value the dialect lacks;
    /// taken by [`Framer::take_undecodable`].
    undecodable: Vec<Undecodable>,
    /// The bytes of the frame last returned when it was signed (for the signature check,
    /// which needs them as received); `None` after an unsigned one.
    pub last_signed: Option<Vec<u8>>,
}

impl Framer {
    pub fn new() -> Self {
        Framer::default()
    }

    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes held that are not yet a whole frame.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// The next complete, valid frame, or `None` until more bytes arrive.
    pub fn next_message(&mut self) -> Option<(MavHeader, MavMessage, MavlinkVersion)> {
        self.next_inner(false)
    }

    /// Like [`Framer::next_message`], for input that is complete (a datagram): a frame that
    /// claims more bytes than there are is a truncated one, and the search goes on after its
    /// start byte.
    pub fn next_message_in_complete_input(
        &mut self,
    ) -> Option<(MavHeader, MavMessage, MavlinkVersion)> {
        self.next_inner(true)
    }

    fn next_inner(&mut self, complete: bool) -> Option<(MavHeader, MavMessage, MavlinkVersion)> {
        loop {
            let start = self.buf.iter().position(|b| *b == STX_V1 || *b == STX_V2)?;
            if start > 0 {
                self.skipped_bytes += start as u64;
                self.buf.drain(..start);
            }
            let v2 = self.buf[0] == STX_V2;
            let total = match (v2, self.buf.get(1), self.buf.get(2)) {
                (false, Some(len), _) => Some(8 + *len as usize),
                (true, Some(len), Some(flags)) => {
                    Some(12 + *len as usize + if flags & IFLAG_SIGNED != 0 { 13 } else { 0 })
                }
                _ => None,
            };
            let total = match total {
                Some(t) if self.buf.len() >= t => t,
                _ if complete => {
                    self.skipped_bytes += 1;
                    self.buf.drain(..1);
                    continue;
                }
                _ => return None,
            };
            let version = if v2 {
                MavlinkVersion::V2
            } else {
                MavlinkVersion::V1
            };
            // The checksum first (a raw frame), then the fields: a frame whose checksum holds but
            // whose fields do not decode is a whole frame, dropped and counted as such.
            let mut reader = MavlinkReader::new(&self.buf[..total]);
            let raw = match reader.read_raw_message::<MavMessage>(version) {
                Ok(raw) => raw,
                Err(_) => {
                    if self.skip_unreadable(total, v2, complete) {
                        continue;
                    }
                    return None;
                }
            };
            let header = MavHeader {
                system_id: raw.system_id(),
                component_id: raw.component_id(),
                sequence: raw.sequence(),
            };
            match MavMessage::parse(version, raw.message_id(), raw.payload()) {
                Ok(msg) => {
                    self.last_signed =
                        (v2 && self.buf[2] & IFLAG_SIGNED != 0).then(|| self.buf[..total].to_vec());
                    self.buf.drain(..total);
                    return Some((header, msg, version));
                }
                Err(e) => {
                    let why = match e {
                        ParserError::InvalidEnum { enum_type, value } => {
                            format!("{enum_type} {value} unknown")
                        }
                        other => other.to_string(),
                    };
                    self.undecodable.push(Undecodable {
                        message_id: raw.message_id(),
                        header,
                        why,
                    });
                    self.buf.drain(..total);
                }
            }
        }
    }

    /// Skips a frame of `total` bytes at the buffer's start that did not read (MAVLink 2 when
    /// `v2`): whole when it is another dialect's message and what follows says it was a frame
    /// (the next start byte, or the end of `complete` input), so that a false start byte in
    /// garbage with an unknown id never swallows the real frame after it; else its start byte
    /// alone, a bad frame (a corrupt one, or not a frame). Returns false when the next byte
    /// must come first.
    fn skip_unreadable(&mut self, total: usize, v2: bool, complete: bool) -> bool {
        if !may_be_ours(&self.buf[..total], v2) {
            match self.buf.get(total) {
                Some(&b) if b == STX_V1 || b == STX_V2 => {
                    self.unknown_frames += 1;
                    self.buf.drain(..total);
                    return true;
                }
                None if complete => {
                    self.unknown_frames += 1;
                    self.buf.clear();
                    return false;
                }
                None => return false,
                Some(_) => {}
            }
        }
        // Not a frame after all (or a corrupt one): resynchronise one byte on.
        self.bad_frames += 1;
        self.skipped_bytes += 1;
        self.buf.drain(..1);
        true
    }

    /// The frames dropped as undecodable since the last call.
    pub fn take_undecodable(&mut self) -> Vec<Undecodable> {
        std::mem::take(&mut self.undecodable)
    }
}

/// Whether `frame` (MAVLink 2 when `v2`) may be of a message the dialect has: its id is one of
/// the dialect's, or its header is not a frame's at all (a MAVLink 2 incompatibility flag
/// other than signing, which no sender sets).
fn may_be_ours(frame: &[u8], v2: bool) -> bool {
    let id = if v2 {
        if frame[2] & !IFLAG_SIGNED != 0 {
            return true;
        }
        u32::from_le_bytes([frame[7], frame[8], frame[9], 0])
    } else {
        u32::from(frame[5])
    };
    MavMessage::default_message_from_id(id).is_some()
}

/// A frame whose checksum was right but whose fields this dialect cannot represent (an enum
/// value it does not list): dropped, and counted where the unit reports what it drops.
#[derive(Debug, Clone, PartialEq)]
pub struct Undecodable {
    pub message_id: u32,
    pub header: MavHeader,
    /// What could not be decoded, e.g. "MavType 250 unknown".
    pub why: String,
}

impl Undecodable {
    /// The message's name, or its id when the dialect has no such message.
    pub fn message_name(&self) -> String {
        MavMessage::default_message_from_id(self.message_id).map_or_else(
            || format!("message {}", self.message_id),
            |m| m.message_name().to_string(),
        )
    }
}

impl std::fmt::Display for Undecodable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} from {}/{}: {}",
            self.message_name(),
            self.header.system_id,
            self.header.component_id,
            self.why
        )
    }
}

/// Every valid message of one UDP datagram.
pub fn parse_datagram(bytes: &[u8]) -> (Vec<(MavHeader, MavMessage)>, Framer) {
    let (msgs, f) = parse_datagram_signed(bytes);
    (msgs.into_iter().map(|(h, m, _)| (h, m)).collect(), f)
}

/// Like [`parse_datagram`], with the bytes of each signed frame ([`Framer::last_signed`]).
#[allow(clippy::type_complexity)]
pub fn parse_datagram_signed(
    bytes: &[u8],
) -> (Vec<(MavHeader, MavMessage, Option<Vec<u8>>)>, Framer) {
    let mut f = Framer::new();
    f.push(bytes);
    let mut out = Vec::new();
    while let Some((h, m, _)) = f.next_message_in_complete_input() {
        out.push((h, m, f.last_signed.take()));
    }
    (out, f)
}

/// A MAVLink 2 frame of `msg`.
pub fn encode(header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut out = Vec::with_capacity(280);
    mavlink_core::write_versioned_msg(&mut out, MavlinkVersion::V2, header, msg)
        .expect("writing to a Vec cannot fail");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mavlink::dialect::sans::*;
    use mavlink_core::MessageData;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn header(seq: u8) -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        }
    }

    #[test]
    fn garbage_truncation_and_corruption_never_hide_the_next_frame() {
        let good = encode(header(1), &heartbeat());
        let mut corrupt = encode(header(2), &heartbeat());
        let n = corrupt.len();
        corrupt[n - 3] ^= 0x55;
        let truncated = &encode(header(3), &heartbeat())[..7];
        let mut stream = vec![0x00, 0xFD, 0x13, 0xFE];
        stream.extend_from_slice(&corrupt);
        stream.extend_from_slice(truncated);
        stream.extend_from_slice(&good);
        let (msgs, f) = parse_datagram(&stream);
        assert_eq!(msgs.len(), 1, "{msgs:?}");
        assert_eq!(msgs[0].0.sequence, 1);
        assert!(f.bad_frames >= 1);
    }

    #[test]
    fn a_stream_split_anywhere_reassembles() {
        let a = encode(header(5), &heartbeat());
        let b = encode(header(6), &heartbeat());
        let all: Vec<u8> = a.iter().chain(b.iter()).copied().collect();
        for cut in 0..all.len() {
            let mut f = Framer::new();
            f.push(&all[..cut]);
            let mut seen = Vec::new();
            while let Some((h, _, _)) = f.next_message() {
                seen.push(h.sequence);
            }
            f.push(&all[cut..]);
            while let Some((h, _, _)) = f.next_message() {
                seen.push(h.sequence);
            }
            assert_eq!(seen, vec![5, 6], "cut at {cut}");
        }
    }

    #[test]
    fn mavlink1_frames_are_read() {
        let mut v1 = Vec::new();
        mavlink_core::write_versioned_msg(&mut v1, MavlinkVersion::V1, header(9), &heartbeat())
            .unwrap();
        let (msgs, _) = parse_datagram(&v1);
        assert_eq!(msgs.len(), 1);
    }

    /// A HEARTBEAT frame whose MAV_TYPE byte is `mavtype`, its checksum made right again.
    fn heartbeat_of_type(seq: u8, mavtype: u8) -> Vec<u8> {
        let mut f = encode(header(seq), &heartbeat());
        f[10 + 4] = mavtype; // the payload starts after the 10-byte header; type follows custom_mode
        let n = f.len();
        let crc = mavlink_core::calculate_crc(&f[1..n - 2], HEARTBEAT_DATA::EXTRA_CRC);
        f[n - 2..].copy_from_slice(&crc.to_le_bytes());
        f
    }

    #[test]
    fn a_frame_with_a_value_the_dialect_lacks_is_dropped_whole_and_counted() {
        let mut stream = heartbeat_of_type(1, 250);
        stream.extend_from_slice(&heartbeat_of_type(2, MavType::MAV_TYPE_GCS as u8));
        let mut f = Framer::new();
        f.push(&stream);
        let (h, msg, _) = f.next_message().expect("the second frame decodes");
        assert_eq!(h.sequence, 2);
        assert!(matches!(msg, MavMessage::HEARTBEAT(hb) if hb.mavtype == MavType::MAV_TYPE_GCS));
        assert!(f.next_message().is_none());
        // Dropped as one frame: no byte of it was taken for garbage, no checksum failed.
        assert_eq!((f.skipped_bytes, f.bad_frames), (0, 0));
        let dropped = f.take_undecodable();
        assert_eq!(dropped.len(), 1);
        assert_eq!(dropped[0].header.sequence, 1);
        assert_eq!(
            dropped[0].to_string(),
            "HEARTBEAT from 1/1: MavType 250 unknown"
        );
        assert!(f.take_undecodable().is_empty());
    }

    /// A MAVLink 2 frame of a message id the dialect does not have (ArduPilot's AHRS, 163),
    /// its checksum made with some CRC_EXTRA, as its sender would.
    fn foreign_frame(seq: u8, id: u32) -> Vec<u8> {
        let payload = [7u8; 28];
        let mut f = vec![STX_V2, payload.len() as u8, 0, 0, seq, 1, 1];
        f.extend_from_slice(&id.to_le_bytes()[..3]);
        f.extend_from_slice(&payload);
        let crc = mavlink_core::calculate_crc(&f[1..], 127);
        f.extend_from_slice(&crc.to_le_bytes());
        f
    }

    #[test]
    fn another_dialects_message_is_skipped_whole_and_not_counted_as_damage() {
        assert!(MavMessage::default_message_from_id(163).is_none());
        // On a stream, between two of ours, and at the end of a datagram.
        let mut stream = encode(header(1), &heartbeat());
        stream.extend_from_slice(&foreign_frame(2, 163));
        stream.extend_from_slice(&encode(header(3), &heartbeat()));
        stream.extend_from_slice(&foreign_frame(4, 163));
        let (msgs, f) = parse_datagram(&stream);
        let seqs: Vec<u8> = msgs.iter().map(|m| m.0.sequence).collect();
        assert_eq!(seqs, vec![1, 3]);
        assert_eq!((f.unknown_frames, f.bad_frames, f.skipped_bytes), (2, 0, 0));
        // Split anywhere, a stream gives the same.
        for cut in 0..stream.len() {
            let mut f = Framer::new();
            let mut seen = Vec::new();
            for part in [&stream[..cut], &stream[cut..]] {
                f.push(part);
                while let Some((h, _, _)) = f.next_message() {
                    seen.push(h.sequence);
                }
            }
            assert_eq!(seen, vec![1, 3], "cut at {cut}");
            assert_eq!(f.bad_frames, 0, "cut at {cut}");
        }
        // A start byte in garbage with an unknown id does not hide the frame inside it.
        let mut garbage = vec![STX_V2, 40, 0, 0, 0, 1, 1, 0xA3, 0, 0];
        garbage.extend_from_slice(&encode(header(5), &heartbeat()));
        let (msgs, _) = parse_datagram(&garbage);
        assert_eq!(
            msgs.iter().map(|m| m.0.sequence).collect::<Vec<_>>(),
            vec![5]
        );
    }

    #[test]
    fn a_command_id_the_dialect_lacks_decodes() {
        for id in [42428u16, 31999, 65535] {
            let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                command: id,
                target_system: 1,
                param1: 1.5,
                ..Default::default()
            });
            let (msgs, f) = parse_datagram(&encode(header(3), &cmd));
            assert_eq!(msgs.len(), 1, "{id}");
            assert!(
                matches!(&msgs[0].1, MavMessage::COMMAND_LONG(c) if c.command == id && c.param1 == 1.5)
            );
            assert!(f.undecodable.is_empty());
        }
    }
}
