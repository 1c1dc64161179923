//! The simulator: a truth trajectory and the sensors that observe it. Seeded and deterministic:
//! the same scenario and seed give bit-identical measurements.

pub mod scenarios;
pub mod sensors;
pub mod vehicle;

use crate::estimator::angles::wrap_2pi;
use crate::estimator::compass::wmm_declination_rad;
use crate::estimator::geo::{GeoPoint, LocalFrame};
use crate::measurement::Measurement;
use nalgebra::{Vector2, Vector3};
use sensors::{SensorConfig, Sensors};
use vehicle::{integrate, kinematics, CurrentField, Pilot, VehicleState};

pub use scenarios::{find as find_scenario, Scenario, SCENARIOS};

/// Everything that defines one simulated run, built by a named scenario.
pub struct ScenarioSpec {
    /// The start point; the simulator's own NED frame has its origin here.
    pub start: GeoPoint,
    /// UTC at t = 0, s since 1970.
    pub utc_at_t0_s: f64,
    /// Length of the run when --duration is not given, s.
    pub default_duration_s: f64,
    /// Heading at the start, rad.
    pub initial_heading_rad: f64,
    pub pilot: Box<dyn Pilot>,
    pub sensors: SensorConfig,
    pub current: CurrentField,
    /// Parameter values this experiment was run with (the paper's gains), applied over the
    /// registry defaults and under the user's --set.
    pub params: Vec<(&'static str, f64)>,
    /// The compass was swung and its deviation table is loaded into the filter.
    pub calibrated_compass: bool,
    /// The start point is surveyed and given to the filter as its origin.
    pub origin_given: bool,
}

/// The truth at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    pub t_s: f64,
    pub vehicle: VehicleState,
    /// Ground velocity, NED, m/s.
    pub vel_ned_m_s: Vector3<f64>,
    /// Current, north and east, m/s.
    pub current_ne_m_s: Vector2<f64>,
}

/// A running simulation.
pub struct Simulation {
    spec_start: GeoPoint,
    utc_at_t0_s: f64,
    frame: LocalFrame,
    pilot: Box<dyn Pilot>,
    current: CurrentField,
    vehicle: VehicleState,
    sensors: Sensors,
    /// The true declination: the magnetic model's value plus its typical error (0.3°), rad.
    declination_rad: f64,
    dt_s: f64,
    tick: u64,
    compass_every: u64,
    depth_every: u64,
    /// GPS latency, s: each fix is delivered this long after its time of validity.
    gps_latency_s: f64,
    /// Fixes taken and not yet delivered, oldest first.
    gps_in_flight: std::collections::VecDeque<Measurement>,
}

/// The magnetic model's typical declination error, which the real world adds to it.
const DECLINATION_MODEL_ERROR_RAD: f64 = 0.3 * std::f64::consts::PI / 180.0;

impl Simulation {
    pub fn new(spec: ScenarioSpec, seed: u64) -> Self {
        let cfg = spec.sensors;
        let dt_s = 1.0 / cfg.imu_rate_hz;
        let every = |hz: f64| ((1.0 / hz) / dt_s).round().max(1.0) as u64;
        let declination_rad = wmm_declination_rad(
            spec.start.lat_deg,
            spec.start.lon_deg,
            spec.start.alt_m,
            spec.utc_at_t0_s,
        )
        .unwrap_or(0.0)
            + DECLINATION_MODEL_ERROR_RAD;
        Simulation {
            spec_start: spec.start,
            utc_at_t0_s: spec.utc_at_t0_s,
            frame: LocalFrame::new(spec.start),
            pilot: spec.pilot,
            current: spec.current,
            vehicle: VehicleState {
                pos_ned_m: Vector3::zeros(),
                euler_rad: Vector3::new(0.0, 0.0, spec.initial_heading_rad),
                speed_m_s: 0.0,
            },
            sensors: Sensors::new(cfg, seed),
            declination_rad,
            dt_s,
            tick: 0,
            compass_every: every(cfg.compass_rate_hz),
            depth_every: every(cfg.depth_rate_hz),
            gps_latency_s: 0.0,
            gps_in_flight: std::collections::VecDeque::new(),
        }
    }

    /// The simulator's frame (origin at the start point).
    pub fn frame(&self) -> &LocalFrame {
        &self.frame
    }
    pub fn start(&self) -> GeoPoint {
        self.spec_start
    }
    pub fn utc_at_t0_s(&self) -> f64 {
        self.utc_at_t0_s
    }
    /// Simulation step (the IMU period), s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }
    pub fn sensors(&self) -> &Sensors {
        &self.sensors
    }
    pub fn sensors_mut(&mut self) -> &mut Sensors {
        &mut self.sensors
    }
    /// Delivers every GPS fix `latency_s` after the time it was taken (its own time stamp),
    /// as an acoustic fix or a slow receiver does (SIM_GPS_LAT).
    pub fn set_gps_latency_s(&mut self, latency_s: f64) {
        self.gps_latency_s = latency_s.max(0.0);
    }

    /// Runs one IMU period: appends every measurement taken at this instant to `out` (in a fixed
    /// order), returns the truth at it, then moves the vehicle on.
    pub fn step(&mut self, out: &mut Vec<Measurement>) -> Truth {
        let t_s = self.tick as f64 * self.dt_s;
        let cmd = self.pilot.command(t_s, &self.vehicle, self.dt_s);
        let kin = kinematics(&self.vehicle, &cmd, &self.current, t_s, self.dt_s);
        let v = self.vehicle;
        let mut push = |sample| out.push(Measurement { t_s, sample });
        push(self.sensors.imu(&kin, self.dt_s));
        if self.tick % self.compass_every == 0 {
            let mag = wrap_2pi(v.euler_rad.z - self.declination_rad);
            push(self.sensors.compass(t_s, mag, &v, cmd.motor_on));
        }
        if let Some(s) = self
            .sensors
            .water_speed(t_s, self.tick, v.speed_m_s, self.dt_s)
        {
            push(s);
        }
        if self.tick % self.depth_every == 0 {
            push(self.sensors.depth(v.pos_ned_m.z));
        }
        if let Some(err) = self.sensors.gps_error(t_s, v.pos_ned_m.z, self.dt_s) {
            let p = v.pos_ned_m;
            let g = self.frame.to_geo([p.x + err.x, p.y + err.y, p.z]);
            let utc = self.utc_at_t0_s + t_s;
            let fix =
                self.sensors
                    .gps_fix(g.lat_deg, g.lon_deg, g.alt_m, kin.vel_ned_m_s.xy(), utc);
            self.gps_in_flight
                .push_back(Measurement { t_s, sample: fix });
        }
        // Due fixes go out after this instant's own samples: a late fix arrives after them.
        while self
            .gps_in_flight
            .front()
            .is_some_and(|m| t_s - m.t_s >= self.gps_latency_s - 1e-9)
        {
            out.extend(self.gps_in_flight.pop_front());
        }
        integrate(&mut self.vehicle, &cmd, &kin, self.dt_s);
        self.tick += 1;
        Truth {
            t_s,
            vehicle: v,
            vel_ned_m_s: kin.vel_ned_m_s,
            current_ne_m_s: kin.current_ne_m_s,
        }
    }
}
