//! MAVLink links and sensor inputs, each given as a URL, each a task of its own. A link hands
//! every valid message it receives to the core and sends whatever the core gives it; an input
//! hands its bytes to the core. Neither side ever waits for the other: every queue is bounded,
//! and a full one drops what does not fit and counts it ([`LinkStats`]: frames out, frames in,
//! an input's chunks in).
//!
//! | URL | what |
//! |---|---|
//! | `udpout:HOST:PORT` | sends to a ground station (QGroundControl listens on 14550); its replies come back on the same socket |
//! | `udpin:ADDR:PORT` | a server: everything goes to every peer heard in the last 30 s |
//! | `tcpin:ADDR:PORT` | a server: everything goes to every connected client |
//! | `tcpout:HOST:PORT` | a client, reconnecting with backoff |
//! | `serial:DEVICE:BAUD` | a serial port, reopened with backoff when it goes away |

use crate::mavlink::dialect::sans::MavMessage;
use crate::mavlink::frame::{parse_datagram_signed, Framer};
use mavlink_core::MavHeader;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::mpsc;

pub use crate::port::{LinkError, LinkSpec};

/// A message received on a link.
#[derive(Debug, Clone)]
pub struct Incoming {
    pub link: usize,
    pub header: MavHeader,
    pub msg: MavMessage,
    /// The frame's bytes when it was signed (MAVLink 2 signing checks them).
    pub signed: Option<Vec<u8>>,
}

/// Bytes as a sensor input received them, stamped on arrival with the monotonic clock.
///
/// An empty chunk that is not a datagram says a new byte stream began (a serial port
/// reopened, a TCP connection made): a line the old one cut off is not glued to the new one's.
#[derive(Debug, Clone)]
pub struct Chunk {
    pub input: usize,
    pub arrival: Instant,
    pub bytes: Vec<u8>,
    /// The bytes were one datagram (UDP): a line at its end is complete without a newline.
    pub datagram: bool,
}

/// Where a link's received bytes go: MAVLink messages to the component, or raw bytes of a
/// sensor input to its decoder.
#[derive(Debug, Clone)]
pub enum Sink {
    Mavlink {
        link: usize,
        tx: mpsc::Sender<Incoming>,
        /// The link's counters, shared with its [`Link`] ([`open`] hands this one on).
        stats: Arc<LinkStats>,
    },
    Raw {
        input: usize,
        tx: mpsc::Sender<Chunk>,
        /// The input's counters (its chunks dropped on a full queue), shared with its [`Link`].
        stats: Arc<LinkStats>,
    },
}

impl Sink {
    fn stats(&self) -> &LinkStats {
        match self {
            Sink::Mavlink { stats, .. } | Sink::Raw { stats, .. } => stats,
        }
    }

    fn is_closed(&self) -> bool {
        match self {
            Sink::Mavlink { tx, .. } => tx.is_closed(),
            Sink::Raw { tx, .. } => tx.is_closed(),
        }
    }

    /// One datagram, on its own: a bad frame never blocks the next.
    fn datagram(&self, bytes: &[u8]) {
        match self {
            Sink::Mavlink { link, tx, stats } => {
                let (msgs, mut framer) = parse_datagram_signed(bytes);
                stats.undecodable(framer.take_undecodable());
                deliver(tx, stats, *link, msgs)
            }
            Sink::Raw { input, tx, stats } => raw(tx, stats, *input, bytes, true),
        }
    }

    /// The state of one byte stream (a TCP connection, a serial port opening).
    fn stream(&self) -> StreamSink {
        if let Sink::Raw { input, tx, stats } = self {
            raw(tx, stats, *input, &[], false);
        }
        StreamSink {
            sink: self.clone(),
            framer: Framer::new(),
        }
    }
}

fn raw(tx: &mpsc::Sender<Chunk>, stats: &LinkStats, input: usize, bytes: &[u8], datagram: bool) {
    // Never waits: a core that cannot keep up loses input rather than stalling a reader, and
    // counts what it lost.
    let sent = tx.try_send(Chunk {
        input,
        arrival: Instant::now(),
        bytes: bytes.to_vec(),
        datagram,
    });
    if let Err(mpsc::error::TrySendError::Full(_)) = sent {
        stats.dropped_in.fetch_add(1, Ordering::Relaxed);
    }
}

struct StreamSink {
    sink: Sink,
    framer: Framer,
}

impl StreamSink {
    fn bytes(&mut self, bytes: &[u8]) {
        match &self.sink {
            Sink::Mavlink { link, tx, stats } => {
                self.framer.push(bytes);
                let mut msgs = Vec::new();
                while let Some((h, m, _)) = self.framer.next_message() {
                    msgs.push((h, m, self.framer.last_signed.take()));
                }
                stats.undecodable(self.framer.take_undecodable());
                deliver(tx, stats, *link, msgs);
            }
            Sink::Raw { input, tx, stats } => raw(tx, stats, *input, bytes, false),
        }
    }
}

/// Counters a link keeps.
#[derive(Debug, Default)]
pub struct LinkStats {
    /// Outbound frames dropped because the link's queue was full (a slow or absent peer).
    pub dropped_frames: AtomicU64,
    /// Received frames (a sensor input: chunks of bytes) dropped because the core's queue was
    /// full.
    pub dropped_in: AtomicU64,
    /// Received frames with a right checksum that the dialect cannot decode (an enum value it
    /// does not list), dropped.
    pub undecodable: AtomicU64,
    /// The newest of those, described (message, sender, enum and value), for the log.
    pub last_undecodable: std::sync::Mutex<Option<String>>,
}

impl LinkStats {
    fn undecodable(&self, frames: Vec<crate::mavlink::frame::Undecodable>) {
        if let Some(last) = frames.last() {
            self.undecodable
                .fetch_add(frames.len() as u64, Ordering::Relaxed);
            if let Ok(mut l) = self.last_undecodable.lock() {
                *l = Some(last.to_string());
            }
        }
    }

    /// Frames received and dropped, for whatever reason (SYS_STATUS `errors_comm`).
    pub fn dropped_received(&self) -> u64 {
        self.undecodable.load(Ordering::Relaxed) + self.dropped_in.load(Ordering::Relaxed)
    }
}

/// Frames and chunks received and dropped on every link and sensor input, for whatever reason
/// (SYS_STATUS `errors_comm`, the page's "received" count): the links' undecodable frames and
/// queue overflows, and the inputs' chunks lost on a full queue.
pub fn received_dropped(links: &[Link], inputs: &[Link]) -> u64 {
    let links: u64 = links.iter().map(|l| l.stats.dropped_received()).sum();
    let inputs: u64 = inputs
        .iter()
        .map(|l| l.stats.dropped_in.load(Ordering::Relaxed))
        .sum();
    links + inputs
}

/// The core's side of a link.
pub struct Link {
    pub spec: LinkSpec,
    tx: mpsc::Sender<Arc<[u8]>>,
    pub stats: Arc<LinkStats>,
}

impl Link {
    /// Queues a frame; never waits.
    pub fn send(&self, frame: Arc<[u8]>) {
        if self.tx.try_send(frame).is_err() {
            self.stats
                .dropped_frames
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

const QUEUE: usize = 512;
/// A udpin peer silent for this long gets nothing more.
const PEER_TIMEOUT: Duration = Duration::from_secs(30);
const BACKOFF_MIN: Duration = Duration::from_millis(250);
const BACKOFF_MAX: Duration = Duration::from_secs(5);

/// Starts the task (or threads) of a link. Errors that can only be the user's (an address that
/// does not parse, a port in use) come back at once; a device or peer that is absent is retried.
pub async fn open(spec: LinkSpec, sink: Sink) -> Result<Link, LinkError> {
    let (tx, rx) = mpsc::channel::<Arc<[u8]>>(QUEUE);
    let stats = match &sink {
        Sink::Mavlink { stats, .. } | Sink::Raw { stats, .. } => stats.clone(),
    };
    let url = spec.to_string();
    let fail = |why: String| LinkError {
        url: url.clone(),
        why,
    };
    match &spec {
        LinkSpec::UdpOut(addr) => {
            let target: SocketAddr = tokio::net::lookup_host(addr)
                .await
                .map_err(|e| fail(e.to_string()))?
                .next()
                .ok_or_else(|| fail("no address".into()))?;
            let bind: SocketAddr = if target.is_ipv6() {
                "[::]:0"
            } else {
                "0.0.0.0:0"
            }
            .parse()
            .expect("literal");
            let sock = tokio::net::UdpSocket::bind(bind)
                .await
                .map_err(|e| fail(e.to_string()))?;
            tokio::spawn(udp_task(sock, Some(target), sink, rx));
        }
        LinkSpec::UdpIn(addr) => {
            let sock = tokio::net::UdpSocket::bind(addr)
                .await
                .map_err(|e| fail(e.to_string()))?;
            tokio::spawn(udp_task(sock, None, sink, rx));
        }
        LinkSpec::TcpIn(addr) => {
            let listener = tokio::net::TcpListener::bind(addr)
                .await
                .map_err(|e| fail(e.to_string()))?;
            tokio::spawn(tcp_server(listener, sink, rx));
        }
        LinkSpec::TcpOut(addr) => {
            tokio::spawn(tcp_client(addr.clone(), sink, rx));
        }
        LinkSpec::Serial { device, baud } => {
            spawn_serial(device.clone(), *baud, sink, rx);
        }
    }
    Ok(Link { spec, tx, stats })
}

type Received = (MavHeader, MavMessage, Option<Vec<u8>>);

fn deliver(incoming: &mpsc::Sender<Incoming>, stats: &LinkStats, link: usize, msgs: Vec<Received>) {
    for (header, msg, signed) in msgs {
        // The core is never made to wait on a link, nor a link on the core: overflow is dropped,
        // and counted.
        let sent = incoming.try_send(Incoming {
            link,
            header,
            msg,
            signed,
        });
        if let Err(mpsc::error::TrySendError::Full(_)) = sent {
            stats.dropped_in.fetch_add(1, Ordering::Relaxed);
        }
    }
}

async fn udp_task(
    sock: tokio::net::UdpSocket,
    target: Option<SocketAddr>,
    sink: Sink,
    mut rx: mpsc::Receiver<Arc<[u8]>>,
) {
    let mut peers: HashMap<SocketAddr, Instant> = HashMap::new();
    let mut buf = vec![0u8; 65_536];
    loop {
        tokio::select! {
            r = sock.recv_from(&mut buf) => match r {
                Ok((n, from)) => {
                    if target.is_none() {
                        peers.insert(from, Instant::now());
                    }
                    sink.datagram(&buf[..n]);
                }
                // ICMP port unreachable from an absent ground station, and the like: go on.
                Err(_) => tokio::time::sleep(Duration::from_millis(10)).await,
            },
            frame = rx.recv() => {
                let Some(frame) = frame else { return };
                match target {
                    Some(t) => { let _ = sock.send_to(&frame, t).await; }
                    None => {
                        let now = Instant::now();
                        peers.retain(|_, seen| now.duration_since(*seen) < PEER_TIMEOUT);
                        for p in peers.keys() {
                            let _ = sock.send_to(&frame, p).await;
                        }
                    }
                }
            }
        }
    }
}

/// Reads a byte stream into the core until it ends.
async fn read_stream<R: AsyncReadExt + Unpin>(mut r: R, sink: Sink) {
    let mut stream = sink.stream();
    let mut buf = [0u8; 4096];
    loop {
        match r.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(n) => stream.bytes(&buf[..n]),
        }
    }
}

async fn tcp_server(
    listener: tokio::net::TcpListener,
    sink: Sink,
    mut rx: mpsc::Receiver<Arc<[u8]>>,
) {
    let mut clients: Vec<mpsc::Sender<Arc<[u8]>>> = Vec::new();
    loop {
        tokio::select! {
            accepted = listener.accept() => {
                let Ok((stream, _)) = accepted else { continue };
                let _ = stream.set_nodelay(true);
                let (r, mut w) = stream.into_split();
                let (ctx, mut crx) = mpsc::channel::<Arc<[u8]>>(QUEUE);
                clients.push(ctx);
                tokio::spawn(read_stream(r, sink.clone()));
                tokio::spawn(async move {
                    while let Some(f) = crx.recv().await {
                        if w.write_all(&f).await.is_err() {
                            return;
                        }
                    }
                });
            }
            frame = rx.recv() => {
                let Some(frame) = frame else { return };
                clients.retain(|c| !c.is_closed());
                for c in &clients {
                    // One client that does not read loses frames; the others do not wait for it.
                    if let Err(mpsc::error::TrySendError::Full(_)) = c.try_send(frame.clone()) {
                        sink.stats().dropped_frames.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
    }
}

async fn tcp_client(addr: String, sink: Sink, mut rx: mpsc::Receiver<Arc<[u8]>>) {
    let mut backoff = BACKOFF_MIN;
    loop {
        let stream = match tokio::net::TcpStream::connect(&addr).await {
            Ok(s) => s,
            Err(_) => {
                // Frames meanwhile are dropped rather than queued for a peer that is not there.
                let deadline = tokio::time::sleep(backoff);
                tokio::pin!(deadline);
                loop {
                    tokio::select! {
                        _ = &mut deadline => break,
                        f = rx.recv() => if f.is_none() { return },
                    }
                }
                backoff = (backoff * 2).min(BACKOFF_MAX);
                continue;
            }
        };
        backoff = BACKOFF_MIN;
        let _ = stream.set_nodelay(true);
        let (r, mut w) = stream.into_split();
        let reader = tokio::spawn(read_stream(r, sink.clone()));
        loop {
            tokio::select! {
                f = rx.recv() => {
                    let Some(f) = f else { return };
                    if w.write_all(&f).await.is_err() { break; }
                }
                _ = tokio::time::sleep(Duration::from_millis(500)) => {
                    if reader.is_finished() { break; }
                }
            }
        }
        reader.abort();
    }
}

/// A serial port in two threads (serialport is blocking): one reads and reopens, one writes.
fn spawn_serial(device: String, baud: u32, sink: Sink, mut rx: mpsc::Receiver<Arc<[u8]>>) {
    type Port = Box<dyn serialport::SerialPort>;
    let writer: Arc<std::sync::Mutex<Option<Port>>> = Arc::new(std::sync::Mutex::new(None));
    let w = writer.clone();
    std::thread::spawn(move || {
        while let Some(frame) = rx.blocking_recv() {
            let mut guard = w.lock().unwrap_or_else(|p| p.into_inner());
            if let Some(port) = guard.as_mut() {
                if port.write_all(&frame).is_err() {
                    *guard = None;
                }
            }
        }
    });
    std::thread::spawn(move || {
        let mut backoff = BACKOFF_MIN;
        let mut reported = false;
        let mut buf = [0u8; 1024];
        loop {
            let port = serialport::new(&device, baud)
                .timeout(Duration::from_millis(100))
                .open();
            let mut port = match port {
                Ok(p) => {
                    if reported {
                        eprintln!("sans: serial {device}: open again");
                    }
                    p
                }
                Err(e) => {
                    // Said once, not at every retry: an absent device is a state, not an event.
                    if !reported {
                        eprintln!("sans: serial {device}: cannot open ({e}); retrying");
                        reported = true;
                    }
                    std::thread::sleep(backoff);
                    backoff = (backoff * 2).min(BACKOFF_MAX);
                    continue;
                }
            };
            backoff = BACKOFF_MIN;
            if let Ok(clone) = port.try_clone() {
                *writer.lock().unwrap_or_else(|p| p.into_inner()) = Some(clone);
            }
            let mut stream = sink.stream();
            loop {
                match port.read(&mut buf) {
                    Ok(0) => {}
                    Ok(n) => stream.bytes(&buf[..n]),
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                    // The device went away (USB unplugged): close and reopen.
                    Err(e) => {
                        eprintln!("sans: serial {device}: lost ({e}); reopening");
                        reported = true;
                        break;
                    }
                }
                if sink.is_closed() {
                    return;
                }
            }
            *writer.lock().unwrap_or_else(|p| p.into_inner()) = None;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_a_full_core_queue_cannot_take_is_counted_in_and_out() {
        use crate::mavlink::dialect::sans::{
            MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
        };
        let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        let frame = crate::mavlink::frame::encode(MavHeader::default(), &heartbeat);
        // A MAVLink link: three frames in one datagram, room for one.
        let (tx, mut rx) = mpsc::channel(1);
        let stats = Arc::new(LinkStats::default());
        let link_stats = stats.clone();
        let sink = Sink::Mavlink {
            link: 0,
            tx,
            stats: stats.clone(),
        };
        sink.datagram(&frame.repeat(3));
        assert_eq!(stats.dropped_in.load(Ordering::Relaxed), 2);
        assert_eq!(stats.dropped_received(), 2);
        assert!(rx.try_recv().is_ok() && rx.try_recv().is_err());
        // A sensor input: datagrams and a stream's bytes, room for two chunks.
        let (tx, mut rx) = mpsc::channel(2);
        let stats = Arc::new(LinkStats::default());
        let sink = Sink::Raw {
            input: 0,
            tx,
            stats: stats.clone(),
        };
        sink.datagram(b"$GPGGA,1\n");
        let mut stream = sink.stream();
        stream.bytes(b"$GPGGA,2\n");
        stream.bytes(b"$GPGGA,3\n");
        assert_eq!(stats.dropped_in.load(Ordering::Relaxed), 2);
        assert_eq!(rx.try_recv().unwrap().bytes, b"$GPGGA,1\n");
        assert!(
            rx.try_recv().unwrap().bytes.is_empty(),
            "the stream's start"
        );
        assert!(rx.try_recv().is_err());
        // A queue with room again takes what comes next, and nothing more is counted.
        stream.bytes(b"$GPGGA,4\n");
        assert_eq!(rx.try_recv().unwrap().bytes, b"$GPGGA,4\n");
        assert_eq!(stats.dropped_in.load(Ordering::Relaxed), 2);
        // The outbound queue is counted as before.
        let (out_tx, _out_rx) = mpsc::channel(1);
        let link = Link {
            spec: LinkSpec::UdpOut("127.0.0.1:9".into()),
            tx: out_tx,
            stats: link_stats,
        };
        link.send(frame.clone().into());
        link.send(frame.into());
        assert_eq!(link.stats.dropped_frames.load(Ordering::Relaxed), 1);
        // What the unit reports as received and dropped (SYS_STATUS errors_comm, the page):
        // the link's two frames and the input's two chunks, not the frame it could not send.
        let (input_tx, _input_rx) = mpsc::channel(1);
        let input = Link {
            spec: LinkSpec::UdpIn("127.0.0.1:10110".into()),
            tx: input_tx,
            stats,
        };
        assert_eq!(received_dropped(&[link], &[input]), 4);
    }
}
