//! The log calibration (SANS_LC_*) through the complementary filter, on a simulated boat with
//! NMEA-like instruments: compass, water speed and GPS at 1 Hz, no IMU.

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use sans::estimator::geo::{GeoPoint, LocalFrame};
use sans::estimator::{ComplementaryFilter, Estimator, FilterConfig};
use sans::measurement::*;
use sans::params::Params;

const CURRENT_NE_M_S: [f64; 2] = [0.12, -0.08];

/// The boat's heading at second `k`, deg: legs of 150 s on four headings, as a sailing boat's
/// beats, reaches and runs.
fn heading_deg(k: u32) -> f64 {
    [40.0, 320.0, 180.0, 90.0][(k / 150) as usize % 4]
}

/// Sails `seconds` at 1 Hz (2.2–2.8 m/s through the water, a current of 0.14 m/s) with a log reading 10 % low and the track through the water 5° to
/// starboard of the compass heading; GPS is withheld from `outage_from_s` on. The filter's end
/// error, m, and its state at the outage's start.
fn sail(params: &Params, seconds: u32, outage_from_s: u32) -> (f64, sans::estimator::NavState) {
    let cfg = FilterConfig::from_params(params);
    let mut f = ComplementaryFilter::new(cfg);
    let frame = LocalFrame::new(GeoPoint::new(46.2, 6.17, 0.0));
    let current = Vector2::from(CURRENT_NE_M_S);
    let mut truth = Vector2::zeros();
    let mut at_outage = None;
    // GPS positions with ±1 m of noise per axis.
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(5);
    for k in 0..=seconds {
        let t_s = k as f64;
        let psi = heading_deg(k).to_radians();
        let u_m_s = 2.5 + 0.3 * (t_s / 11.0).sin();
        f.handle(&Measurement {
            t_s,
            sample: Sample::Compass(CompassSample::compass(psi)),
        });
        f.handle(&Measurement {
            t_s,
            sample: Sample::WaterSpeed(WaterSpeedSample {
                speed_m_s: 0.9 * u_m_s,
            }),
        });
        if k < outage_from_s {
            let noise = Vector2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let z = truth + noise;
            let p = frame.to_geo([z.x, z.y, 0.0]);
            f.handle(&Measurement {
                t_s,
                sample: Sample::Gps(GpsFix {
                    lat_deg: p.lat_deg,
                    lon_deg: p.lon_deg,
                    alt_m: 0.0,
                    fix: FixType::Fix3d,
                    hdop: None,
                    satellites: None,
                    cog_rad: None,
                    sog_m_s: None,
                    utc_unix_s: None,
                }),
            });
        } else if at_outage.is_none() {
            at_outage = Some(f.state());
        }
        let track = psi + 5.0_f64.to_radians();
        truth += Vector2::new(track.cos(), track.sin()) * u_m_s + current;
    }
    let s = f.state();
    // The state is at the last measurement's time, the truth one second on: step it back.
    let psi = heading_deg(seconds).to_radians();
    let track = psi + 5.0_f64.to_radians();
    let u = 2.5 + 0.3 * (seconds as f64 / 11.0).sin();
    let truth_then = truth - Vector2::new(track.cos(), track.sin()) * u - current;
    ((s.pos_ne_m - truth_then).norm(), at_outage.unwrap_or(s))
}

fn params(log_cal: bool) -> Params {
    let mut p = Params::default();
    p.set("SANS_DECL_AUTO", 0.0).unwrap();
    p.set("SANS_LC_EN", if log_cal { 1.0 } else { 0.0 })
        .unwrap();
    p
}

#[test]
fn a_log_10_percent_low_and_5_degrees_off_is_learnt_and_dead_reckons_10_minutes_without_gps() {
    // 40 min with GPS, then 10 min (1500 m) without.
    let (err_m, learnt) = sail(&params(true), 3000, 2400);
    let (paper_err_m, _) = sail(&params(false), 3000, 2400);
    let scale = learnt.speed_scale;
    let cur = learnt.current_ne_m_s;
    eprintln!(
        "learnt: scale {scale:.4}, current ({:.3}, {:.3}) m/s; after 10 min without GPS {err_m:.1} m (the paper's filter {paper_err_m:.1} m)",
        cur.x, cur.y
    );
    assert!((scale - 1.0 / 0.9).abs() < 0.01, "scale {scale}");
    assert!(
        (cur - Vector2::from(CURRENT_NE_M_S)).norm() < 0.02,
        "current {cur:?}"
    );
    assert!(err_m < 5.0, "{err_m} m off after 10 min");
    assert!(
        paper_err_m > 20.0 * err_m,
        "the paper's filter: {paper_err_m} m"
    );
}
