//! The named scenarios: the paper's experiments, and the AUV survey that `sans run` will use.
//!
//! Every scenario starts with at least 30 s at rest, in which the filter calibrates its gyro
//! biases and initialises its attitude (filter.md: the 1000 s bias filter is far too slow to
//! rescue a run that starts with a ±0.5 °/s bias).

use super::sensors::{GpsModel, SensorConfig, SpeedSensor};
use super::vehicle::{Agility, CurrentField, Phase, PhasePilot, TiltTablePilot};
use super::ScenarioSpec;
use crate::estimator::geo::GeoPoint;
use nalgebra::Vector3;

/// Feet to metres.
pub const FT: f64 = 0.3048;

/// Time at rest at the start of every scenario, s.
pub const REST_S: f64 = 30.0;

/// A named scenario.
pub struct Scenario {
    pub name: &'static str,
    pub summary: &'static str,
    build: fn() -> ScenarioSpec,
}

impl Scenario {
    pub fn build(&self) -> ScenarioSpec {
        (self.build)()
    }
}

pub static SCENARIOS: &[Scenario] = &[
    Scenario {
        name: "tilt-table",
        summary: "Fig. 3: 45° pitch and roll excursions at 5°/s on a tilt table, 30 s holds",
        build: tilt_table,
    },
    Scenario {
        name: "bench-still",
        summary: "Figs. 4-5: stationary, water speed 0 typed in, DGPS every 2 s, paper gains",
        build: bench_still,
    },
    Scenario {
        name: "bench-current",
        summary: "Figs. 6-7: stationary heading north, 10 ft/s typed in, DGPS every 2 s: the current converges to -10 ft/s",
        build: bench_current,
    },
    Scenario {
        name: "golf-cart",
        summary: "Figs. 13-17: 120 ft west, 450 ft north downhill, U-turn, back; the filter told 11.6 ft/s throughout",
        build: golf_cart,
    },
    Scenario {
        name: "golf-cart-dr",
        summary: "Fig. 18: a closed 3.2 min course within 160 m of a surveyed start, wheel speed, calibrated compass",
        build: golf_cart_dr,
    },
    Scenario {
        name: "auv-survey",
        summary: "A small AUV lawnmower survey at 1.5 m/s in a 0.3 m/s current, 2 min dives, GPS at the surfacings (default 1 h)",
        build: auv_survey,
    },
];

/// The scenario of that name.
pub fn find(name: &str) -> Option<&'static Scenario> {
    SCENARIOS.iter().find(|s| s.name == name)
}

/// The Naval Postgraduate School, Monterey, where the paper's tests were run.
fn monterey() -> GeoPoint {
    GeoPoint::new(36.5966, -121.8748, 0.0)
}

/// 2026-06-15 18:00 UTC.
const UTC_T0_S: f64 = 1_781_546_400.0;

/// The paper's bench and cart gains, K1..K4, with a hard position reset at each fix (the
/// reading of Fig. 2 under which its bench convergence times come out), and the land DGPS's
/// noise for the Kalman filter.
fn paper_gains(k2: f64, k4: f64) -> Vec<(&'static str, f64)> {
    vec![
        ("SANS_K1", 0.1),
        ("SANS_K2", k2),
        ("SANS_K3", 2.0),
        ("SANS_K4", k4),
        ("SANS_KP", 1.0),
        // The Kalman filter told the land DGPS's noise (filter.md), as a user would configure
        // the receiver they have; the defaults are the sea's.
        ("SANS_KF_GPS_SD", 0.3),
        ("SANS_KF_GPSB_SD", 0.5),
    ]
}

fn deg(d: f64) -> f64 {
    d.to_radians()
}

fn land_sensors(speed: SpeedSensor, gps_interval_s: f64) -> SensorConfig {
    SensorConfig {
        speed,
        gps: GpsModel::land(gps_interval_s),
        ..SensorConfig::sans()
    }
}

fn cart_agility() -> Agility {
    Agility {
        yaw_rate_max: deg(30.0),
        yaw_accel_max: deg(40.0),
        accel_max: 1.5,
        pitch_max: 0.0,
        pitch_rate_max: deg(5.0),
        roll_amplitude: deg(0.5),
        roll_period_s: 1.7,
    }
}

/// A still vehicle: one phase at speed 0.
fn at_rest(heading_rad: f64) -> Box<PhasePilot> {
    Box::new(PhasePilot::new(
        vec![Phase {
            start_s: 0.0,
            heading_rad,
            speed_m_s: 0.0,
            depth_m: 0.0,
        }],
        cart_agility(),
    ))
}

/// Legs `(heading_deg, length_m, speed_m_s)` after the rest, as timed phases, then a stop.
/// Returns the phases and the time the vehicle is told to stop.
fn legs_to_phases(legs: &[(f64, f64, f64)]) -> (Vec<Phase>, f64) {
    let mut phases = vec![Phase {
        start_s: 0.0,
        heading_rad: deg(legs[0].0),
        speed_m_s: 0.0,
        depth_m: 0.0,
    }];
    let mut t = REST_S;
    for &(heading_deg, length_m, speed_m_s) in legs {
        phases.push(Phase {
            start_s: t,
            heading_rad: deg(heading_deg),
            speed_m_s,
            depth_m: 0.0,
        });
        t += length_m / speed_m_s;
    }
    let last = *phases.last().expect("at least one leg");
    phases.push(Phase {
        start_s: t,
        speed_m_s: 0.0,
        ..last
    });
    (phases, t)
}

fn tilt_table() -> ScenarioSpec {
    let rate = deg(5.0);
    let move_s = 45.0 / 5.0;
    let hold_s = 30.0;
    let mut steps = vec![(0.0, Vector3::zeros())];
    let mut t = REST_S;
    // Pitch up, back, down, back; then the same in roll.
    for axis in [1usize, 0] {
        for sign in [1.0, -1.0] {
            for dir in [sign, -sign] {
                let mut r = Vector3::zeros();
                r[axis] = dir * rate;
                steps.push((t, r));
                steps.push((t + move_s, Vector3::zeros()));
                t += move_s + hold_s;
            }
        }
    }
    // K2 = 0.1, the paper's value after its compass work: 0.5 lets vibration spikes through.
    let mut params = paper_gains(0.1, 0.01);
    // On the table the unit is not moving: no speed, no acceleration to compensate.
    params.push(("SANS_ACC_COMP", 0.0));
    ScenarioSpec {
        start: monterey(),
        utc_at_t0_s: UTC_T0_S,
        default_duration_s: t,
        initial_heading_rad: deg(90.0),
        pilot: Box::new(TiltTablePilot { steps }),
        sensors: land_sensors(
            SpeedSensor::Typed {
                rate_hz: 10.0,
                value_m_s: 0.0,
                from_s: 0.0,
                until_s: f64::INFINITY,
            },
            1.0,
        ),
        current: CurrentField::None,
        params,
        calibrated_compass: true,
        origin_given: false,
    }
}

fn bench(
    heading_deg: f64,
    typed_m_s: f64,
    k4: f64,
    duration_s: f64,
    calibrated: bool,
) -> ScenarioSpec {
    ScenarioSpec {
        start: monterey(),
        utc_at_t0_s: UTC_T0_S,
        default_duration_s: duration_s,
        initial_heading_rad: deg(heading_deg),
        pilot: at_rest(deg(heading_deg)),
        sensors: land_sensors(
            SpeedSensor::Typed {
                rate_hz: 10.0,
                value_m_s: typed_m_s,
                from_s: 0.0,
                until_s: f64::INFINITY,
            },
            2.0,
        ),
        current: CurrentField::None,
        params: paper_gains(0.5, k4),
        calibrated_compass: calibrated,
        origin_given: false,
    }
}

fn bench_still() -> ScenarioSpec {
    // Figs. 4 and 5: 160 s after the calibration at rest.
    bench(30.0, 0.0, 0.01, REST_S + 160.0, false)
}

fn bench_current() -> ScenarioSpec {
    bench(0.0, 10.0 * FT, 0.1, 600.0, true)
}

fn golf_cart() -> ScenarioSpec {
    let told = 11.6 * FT;
    let (phases, stop_s) = legs_to_phases(&[
        (270.0, 120.0 * FT, 11.6 * FT),
        (0.0, 450.0 * FT, 15.0 * FT),
        (180.0, 450.0 * FT, 9.5 * FT),
        (90.0, 120.0 * FT, 9.5 * FT),
    ]);
    ScenarioSpec {
        start: monterey(),
        utc_at_t0_s: UTC_T0_S,
        default_duration_s: stop_s + 5.0,
        initial_heading_rad: deg(270.0),
        pilot: Box::new(PhasePilot::new(phases, cart_agility())),
        sensors: land_sensors(
            SpeedSensor::Typed {
                rate_hz: 10.0,
                value_m_s: told,
                from_s: REST_S,
                until_s: stop_s,
            },
            1.0,
        ),
        current: CurrentField::None,
        params: {
            // The typed speed is 11.6 ft/s where the cart does 9.5 to 15: told so, the Kalman
            // filter takes it as the guess it is, and the "current" as what makes up the rest.
            let mut p = paper_gains(0.5, 0.01);
            p.extend([("SANS_KF_SPD_SD", 2.0), ("SANS_KF_CUR_SD", 1.0)]);
            // A typed speed is not a log: set back to 0 by hand as the cart starts to brake,
            // it drops faster than any wheel and then repeats exactly, which the stuck-log
            // detector would take for a fouled log and dead-reckon through the stop.
            p.push(("SANS_LOG_JUMP", 0.0));
            p
        },
        calibrated_compass: false,
        origin_given: false,
    }
}

fn golf_cart_dr() -> ScenarioSpec {
    let v = 3.5;
    let lap = [
        (270.0, 50.0, v),
        (0.0, 120.0, v),
        (90.0, 50.0, v),
        (180.0, 120.0, v),
    ];
    let legs: Vec<_> = lap.iter().chain(lap.iter()).copied().collect();
    let (phases, stop_s) = legs_to_phases(&legs);
    ScenarioSpec {
        start: monterey(),
        utc_at_t0_s: UTC_T0_S,
        default_duration_s: stop_s + 5.0,
        initial_heading_rad: deg(270.0),
        pilot: Box::new(PhasePilot::new(phases, cart_agility())),
        sensors: land_sensors(
            SpeedSensor::Wheel {
                circumference_m: 2.07,
                scale_error: 0.01,
            },
            1.0,
        ),
        current: CurrentField::None,
        params: paper_gains(0.1, 0.01),
        calibrated_compass: true,
        origin_given: true,
    }
}

/// Timing of one survey leg, s.
const AUV_SURFACE_S: f64 = 60.0;
const AUV_DIVE_S: f64 = 120.0;
const AUV_ASCENT_S: f64 = 25.0;
const AUV_CROSS_S: f64 = 20.0;
const AUV_SPEED_M_S: f64 = 1.5;
const AUV_DEPTH_M: f64 = 5.0;
/// Long enough for any --duration a user will ask of a survey (about 12 days).
const AUV_MAX_LEGS: usize = 4096;

fn auv_survey() -> ScenarioSpec {
    let mut phases = vec![Phase {
        start_s: 0.0,
        heading_rad: 0.0,
        speed_m_s: 0.0,
        depth_m: 0.0,
    }];
    let mut t = REST_S;
    for leg in 0..AUV_MAX_LEGS {
        let heading_rad = if leg % 2 == 0 { 0.0 } else { deg(180.0) };
        let at = |start_s, heading_rad, depth_m| Phase {
            start_s,
            heading_rad,
            speed_m_s: AUV_SPEED_M_S,
            depth_m,
        };
        // Each leg starts at the surface on its own heading, so the current is learned at the
        // heading the dive will hold; then the dive, the ascent, and the crossing to the next.
        phases.push(at(t, heading_rad, 0.0));
        phases.push(at(t + AUV_SURFACE_S, heading_rad, AUV_DEPTH_M));
        phases.push(at(t + AUV_SURFACE_S + AUV_DIVE_S, heading_rad, 0.0));
        phases.push(at(
            t + AUV_SURFACE_S + AUV_DIVE_S + AUV_ASCENT_S,
            deg(90.0),
            0.0,
        ));
        t += AUV_SURFACE_S + AUV_DIVE_S + AUV_ASCENT_S + AUV_CROSS_S;
    }
    ScenarioSpec {
        start: GeoPoint::new(36.6100, -121.8900, 0.0),
        utc_at_t0_s: UTC_T0_S,
        default_duration_s: 3600.0,
        initial_heading_rad: 0.0,
        pilot: Box::new(PhasePilot::new(
            phases,
            Agility {
                yaw_rate_max: deg(8.0),
                yaw_accel_max: deg(4.0),
                accel_max: 0.3,
                pitch_max: deg(15.0),
                pitch_rate_max: deg(3.0),
                roll_amplitude: deg(2.0),
                roll_period_s: 8.0,
            },
        )),
        sensors: SensorConfig::sans(),
        current: CurrentField::Ocean {
            speed_m_s: 0.3,
            direction_rad: deg(60.0),
        },
        params: Vec::new(),
        calibrated_compass: true,
        origin_given: false,
    }
}
