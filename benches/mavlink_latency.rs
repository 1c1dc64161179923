//! The MAVLink path on loopback: a measurement arrives, the filter takes it, its ATTITUDE is
//! encoded and sent over UDP, and the frame is received on the other side. p50 and p99 of that
//! whole path, printed; `cargo bench --bench mavlink_latency`. Target (issue 3): p99 under 1 ms.

use nalgebra::Vector3;
use sans::estimator::{ComplementaryFilter, Estimator, FilterConfig};
use sans::mavlink::frame::{encode, parse_datagram};
use sans::mavlink::telemetry::{messages, Context, Stream};
use sans::measurement::{ImuSample, Measurement, Sample};
use std::net::UdpSocket;
use std::time::Instant;

fn main() {
    // `cargo test --all-targets` runs benches with --test-ish arguments: keep that quick.
    let quick = std::env::args().all(|a| a != "--bench");
    let n = if quick { 2_000 } else { 100_000 };
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    tx.connect(rx.local_addr().unwrap()).unwrap();
    let mut f = ComplementaryFilter::new(FilterConfig::default());
    let mut buf = [0u8; 512];
    let mut lat_ns = Vec::with_capacity(n);
    for k in 0..(n + 1000) {
        let t = k as f64 * 0.01;
        let start = Instant::now();
        f.handle(&Measurement {
            t_s: t,
            sample: Sample::Imu(ImuSample {
                gyro_rad_s: Vector3::new(0.01, 0.0, 0.02),
                accel_m_s2: Vector3::new(0.0, 0.0, -9.8),
            }),
        });
        let nav = f.state();
        let ctx = Context {
            time_boot_ms: k as u32,
            nav: &nav,
            last_gps: None,
            received_dropped: 0,
        };
        let header = mavlink_core::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: k as u8,
        };
        for m in messages(Stream::Attitude, &ctx) {
            tx.send(&encode(header, &m)).unwrap();
        }
        let got = rx.recv(&mut buf).unwrap();
        let (msgs, _) = parse_datagram(&buf[..got]);
        assert_eq!(msgs.len(), 1);
        if k >= 1000 {
            lat_ns.push(start.elapsed().as_nanos() as u64);
        }
    }
    lat_ns.sort_unstable();
    let pct = |p: f64| lat_ns[((lat_ns.len() as f64 - 1.0) * p) as usize] as f64 / 1000.0;
    println!(
        "measurement -> filter -> ATTITUDE frame -> UDP loopback -> decoded: p50 {:.1} us, p99 {:.1} us, max {:.1} us over {} samples",
        pct(0.5),
        pct(0.99),
        pct(1.0),
        lat_ns.len()
    );
}
