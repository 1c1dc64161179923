//! Truth: the vehicle's kinematics, the pilots that steer it through a scenario, and the water
//! current field.
//!
//! The vehicle moves through the water at `speed_m_s` along its body x axis; the current carries
//! it over the ground. Euler rates are commanded by a pilot and integrated; the IMU truth
//! (body rates and specific force) is derived analytically from the same rates, so a perfect IMU
//! integrated by a perfect filter reproduces the truth.

use crate::estimator::angles::wrap_pi;
use crate::estimator::common::GRAVITY_M_S2;
use nalgebra::{Vector2, Vector3};
use std::f64::consts::TAU;

/// The true state of the vehicle at one instant. Frame: NED from the scenario's start point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// North, east, down of the start point, m.
    pub pos_ned_m: Vector3<f64>,
    /// Roll, pitch, yaw, rad (ZYX).
    pub euler_rad: Vector3<f64>,
    /// Speed through the water along body x, m/s.
    pub speed_m_s: f64,
}

/// What a pilot asks for during one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Roll, pitch and yaw rates, rad/s.
    pub euler_rate_rad_s: Vector3<f64>,
    /// d(speed)/dt, m/s².
    pub speed_rate_m_s2: f64,
    /// The propulsion motor is running (for the compass's motor interference).
    pub motor_on: bool,
}

/// Steers the vehicle through a scenario.
pub trait Pilot: Send {
    fn command(&mut self, t_s: f64, v: &VehicleState, dt_s: f64) -> Command;
}

/// One timed phase of a mission: hold a heading, a speed through the water and a depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phase {
    /// Start of the phase, s of simulated time.
    pub start_s: f64,
    /// True heading to turn to and hold, rad.
    pub heading_rad: f64,
    /// Speed through the water, m/s.
    pub speed_m_s: f64,
    /// Depth to reach and hold, m.
    pub depth_m: f64,
}

/// Limits of a vehicle's manoeuvres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agility {
    /// Largest yaw rate, rad/s.
    pub yaw_rate_max: f64,
    /// Largest yaw acceleration, rad/s² (keeps the specific force continuous).
    pub yaw_accel_max: f64,
    /// Largest |du/dt|, m/s².
    pub accel_max: f64,
    /// Largest pitch while changing depth, rad.
    pub pitch_max: f64,
    /// Largest pitch rate, rad/s.
    pub pitch_rate_max: f64,
    /// Roll oscillation amplitude while under way (waves, the hull's own rolling), rad.
    pub roll_amplitude: f64,
    /// Roll oscillation period, s.
    pub roll_period_s: f64,
}

/// Follows a list of [`Phase`]s; the motor is off (and the vehicle at rest) until the first
/// phase with a speed.
pub struct PhasePilot {
    phases: Vec<Phase>,
    agility: Agility,
    yaw_rate: f64,
    /// Time the roll oscillation started (first motion), s.
    roll_t0: Option<f64>,
}

impl PhasePilot {
    pub fn new(phases: Vec<Phase>, agility: Agility) -> Self {
        assert!(!phases.is_empty(), "a mission has at least one phase");
        PhasePilot {
            phases,
            agility,
            yaw_rate: 0.0,
            roll_t0: None,
        }
    }

    fn phase_at(&self, t_s: f64) -> Phase {
        let i = self.phases.partition_point(|p| p.start_s <= t_s);
        self.phases[i.saturating_sub(1)]
    }
}

impl Pilot for PhasePilot {
    fn command(&mut self, t_s: f64, v: &VehicleState, dt_s: f64) -> Command {
        let p = self.phase_at(t_s);
        let a = self.agility;
        // Heading: proportional turn rate, rate- and acceleration-limited.
        let want =
            (1.0 * wrap_pi(p.heading_rad - v.euler_rad.z)).clamp(-a.yaw_rate_max, a.yaw_rate_max);
        let step = a.yaw_accel_max * dt_s;
        self.yaw_rate += (want - self.yaw_rate).clamp(-step, step);
        // Speed: first order with a 2 s time constant, acceleration-limited.
        let speed_rate = ((p.speed_m_s - v.speed_m_s) / 2.0).clamp(-a.accel_max, a.accel_max);
        // Depth through pitch: nose down to go deeper.
        let depth_err = p.depth_m - v.pos_ned_m.z;
        let pitch_target = (-0.25 * depth_err).clamp(-a.pitch_max, a.pitch_max);
        let pitch_rate =
            (1.0 * (pitch_target - v.euler_rad.y)).clamp(-a.pitch_rate_max, a.pitch_rate_max);
        // Roll: a sinusoid from the first motion on; commanded as its rate.
        let moving = p.speed_m_s > 0.0 || v.speed_m_s > 0.05;
        if moving && self.roll_t0.is_none() {
            self.roll_t0 = Some(t_s);
        }
        let roll_rate = self.roll_t0.map_or(0.0, |t0| {
            let w = TAU / a.roll_period_s;
            a.roll_amplitude * w * (w * (t_s - t0)).cos()
        });
        Command {
            euler_rate_rad_s: Vector3::new(roll_rate, pitch_rate, self.yaw_rate),
            speed_rate_m_s2: speed_rate,
            motor_on: p.speed_m_s > 0.0,
        }
    }
}

/// A tilt table: the unit does not move, its attitude follows scripted rate steps.
pub struct TiltTablePilot {
    /// `(start_s, euler rates rad/s)`, sorted; each holds until the next.
    pub steps: Vec<(f64, Vector3<f64>)>,
}

impl Pilot for TiltTablePilot {
    fn command(&mut self, t_s: f64, _v: &VehicleState, _dt_s: f64) -> Command {
        let i = self.steps.partition_point(|s| s.0 <= t_s);
        let rate = if i == 0 {
            Vector3::zeros()
        } else {
            self.steps[i - 1].1
        };
        Command {
            euler_rate_rad_s: rate,
            speed_rate_m_s2: 0.0,
            motor_on: false,
        }
    }
}

/// The water current, north and east, m/s, as a function of position and time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CurrentField {
    /// Still water (or dry land).
    None,
    /// A current of `speed_m_s` toward `direction_rad`, whose strength varies ±15 % over two
    /// hours and whose direction swings ±15° across 3 km and ±6° over 80 minutes.
    Ocean { speed_m_s: f64, direction_rad: f64 },
}

impl CurrentField {
    pub fn at(&self, pos_ne_m: Vector2<f64>, t_s: f64) -> Vector2<f64> {
        match *self {
            CurrentField::None => Vector2::zeros(),
            CurrentField::Ocean {
                speed_m_s,
                direction_rad,
            } => {
                let s = speed_m_s * (1.0 + 0.15 * (TAU * t_s / 7200.0).sin());
                let d = direction_rad
                    + 0.26 * (TAU * pos_ne_m.x / 3000.0).sin() * (TAU * pos_ne_m.y / 3000.0).cos()
                    + 0.1 * (TAU * t_s / 4800.0).sin();
                Vector2::new(s * d.cos(), s * d.sin())
            }
        }
    }
}

/// Rates and accelerations of the vehicle during one step, for its sensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    /// Ground velocity, NED, m/s.
    pub vel_ned_m_s: Vector3<f64>,
    /// Body rates (p, q, r), rad/s.
    pub gyro_rad_s: Vector3<f64>,
    /// Specific force, body FRD, m/s².
    pub specific_force_m_s2: Vector3<f64>,
    /// Current at the vehicle, north and east, m/s.
    pub current_ne_m_s: Vector2<f64>,
}

/// Body rates, ground velocity and specific force of `v` under command `c`.
pub fn kinematics(
    v: &VehicleState,
    c: &Command,
    current: &CurrentField,
    t_s: f64,
    dt_s: f64,
) -> Kinematics {
    let (sr, cr) = v.euler_rad.x.sin_cos();
    let (sp, cp) = v.euler_rad.y.sin_cos();
    let (sy, cy) = v.euler_rad.z.sin_cos();
    let er = c.euler_rate_rad_s;
    // T⁻¹: Euler rates to body rates.
    let gyro = Vector3::new(
        er.x - sp * er.z,
        cr * er.y + sr * cp * er.z,
        -sr * er.y + cr * cp * er.z,
    );
    let dir = Vector3::new(cp * cy, cp * sy, -sp);
    let ddir = Vector3::new(
        -sp * er.y * cy - cp * sy * er.z,
        -sp * er.y * sy + cp * cy * er.z,
        -cp * er.y,
    );
    let pos_ne = v.pos_ned_m.xy();
    let cur = current.at(pos_ne, t_s);
    let vel = dir * v.speed_m_s + Vector3::new(cur.x, cur.y, 0.0);
    let cur_next = current.at(pos_ne + vel.xy() * dt_s, t_s + dt_s);
    let dcur = (cur_next - cur) / dt_s;
    let accel = dir * c.speed_rate_m_s2 + ddir * v.speed_m_s + Vector3::new(dcur.x, dcur.y, 0.0);
    // f = Rᵀ (a − g), g = (0, 0, +g) in NED.
    let a = accel - Vector3::new(0.0, 0.0, GRAVITY_M_S2);
    let r = nalgebra::Rotation3::from_euler_angles(v.euler_rad.x, v.euler_rad.y, v.euler_rad.z);
    Kinematics {
        vel_ned_m_s: vel,
        gyro_rad_s: gyro,
        specific_force_m_s2: r.transpose() * a,
        current_ne_m_s: cur,
    }
}

/// Advances `v` by one step of `dt_s`.
pub fn integrate(v: &mut VehicleState, c: &Command, k: &Kinematics, dt_s: f64) {
    v.euler_rad += c.euler_rate_rad_s * dt_s;
    v.euler_rad.z = v.euler_rad.z.rem_euclid(TAU);
    v.speed_m_s = (v.speed_m_s + c.speed_rate_m_s2 * dt_s).max(0.0);
    v.pos_ned_m += k.vel_ned_m_s * dt_s;
    // The vehicle floats: it cannot rise above the surface.
    v.pos_ned_m.z = v.pos_ned_m.z.max(0.0);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn at_rest_level_the_accelerometers_read_minus_g() {
        let v = VehicleState {
            pos_ned_m: Vector3::zeros(),
            euler_rad: Vector3::new(0.0, 0.0, 1.0),
            speed_m_s: 0.0,
        };
        let c = Command {
            euler_rate_rad_s: Vector3::zeros(),
            speed_rate_m_s2: 0.0,
            motor_on: false,
        };
        let k = kinematics(&v, &c, &CurrentField::None, 0.0, 0.01);
        assert!((k.specific_force_m_s2 - Vector3::new(0.0, 0.0, -GRAVITY_M_S2)).norm() < 1e-12);
    }

    #[test]
    fn a_turn_at_speed_senses_centripetal_force_to_the_right() {
        let v = VehicleState {
            pos_ned_m: Vector3::zeros(),
            euler_rad: Vector3::zeros(),
            speed_m_s: 3.0,
        };
        let c = Command {
            euler_rate_rad_s: Vector3::new(0.0, 0.0, 0.2),
            speed_rate_m_s2: 0.0,
            motor_on: true,
        };
        let k = kinematics(&v, &c, &CurrentField::None, 0.0, 0.01);
        assert!((k.specific_force_m_s2.y - 0.6).abs() < 1e-12);
        assert!((k.gyro_rad_s.z - 0.2).abs() < 1e-12);
    }
}
