//! MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>): which
//! incoming frames are admitted, our outgoing frames signed, and the timestamps that make a
//! replayed frame useless, kept in a file so that they survive a restart.
//!
//! The SHA-256 signature itself is mavlink-core's ([`MAVLinkV2MessageRaw::calculate_signature`],
//! feature `mav2-message-signing`). Its `SigningData` is not used: its timestamps live only in
//! memory and cannot be seeded, so a frame recorded before a restart would be accepted again.

use super::dialect::sans::MavMessage;
use mavlink_core::{MAVLinkV2MessageRaw, MavHeader};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A 32-byte secret key. Its Debug never shows the bytes (configs get logged).
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

impl SigningKey {
    /// A key written as 64 hexadecimal digits.
    pub fn from_hex(text: &str) -> Result<SigningKey, String> {
        let t = text.trim();
        if t.len() != 64 || !t.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!(
                "a signing key is 64 hexadecimal digits (32 bytes), got {} characters",
                t.chars().count()
            ));
        }
        let mut key = [0u8; 32];
        for (i, k) in key.iter_mut().enumerate() {
            *k = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).expect("checked hex digits");
        }
        Ok(SigningKey(key))
    }
}

/// Signed frames carry this many bytes after the checksum: link id, timestamp, signature.
const SIGNATURE_LEN: usize = 13;
/// 10 µs units between the Unix epoch and 2015-01-01 00:00 UTC, the signing epoch.
const EPOCH_2015_S: u64 = 1_420_070_400;
/// A stream never heard before may start at most this far behind our clock (the spec's minute),
/// 10 µs units.
const NEW_STREAM_SLACK: u64 = 60 * 100_000;

/// What checking the signature of one incoming frame found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// No signature (MAVLink 1, or MAVLink 2 without the signed flag).
    Unsigned,
    /// Signed with our key, and newer than anything before on its stream.
    Good,
    /// Signed, but not with our key (or damaged).
    BadSignature,
    /// Signed with our key, but not newer than the last frame accepted on its stream.
    Replayed,
}

/// Why a frame was refused; each is said once as a STATUSTEXT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Unsigned,
    BadSignature,
    Replayed,
}

impl Refusal {
    /// The STATUSTEXT (at most 50 characters).
    pub fn text(self) -> &'static str {
        match self {
            Refusal::Unsigned => "signing: unsigned PARAM_SET/command refused",
            Refusal::BadSignature => "signing: frame with a wrong signature dropped",
            Refusal::Replayed => "signing: replayed (old timestamp) frame dropped",
        }
    }
}

/// Messages that change the unit: with a key, only a correctly signed frame may carry them.
pub fn is_write(msg: &MavMessage) -> bool {
    matches!(
        msg,
        MavMessage::PARAM_SET(_)
            | MavMessage::PARAM_EXT_SET(_)
            | MavMessage::COMMAND_LONG(_)
            | MavMessage::COMMAND_INT(_)
            | MavMessage::SETUP_SIGNING(_)
    )
}

/// The signing state of the unit: key, our timestamp, the last accepted timestamp of every
/// stream (link id, system id, component id), and the file they are kept in.
pub struct Signer {
    key: SigningKey,
    /// The last timestamp we signed with, 10 µs units since 2015.
    tx: u64,
    streams: HashMap<(u8, u32, u8), u64>,
    file: Option<PathBuf>,
    /// State changed since the file was written.
    dirty: bool,
    /// Frames refused, of every reason.
    pub refused: u64,
    said: [bool; 3],
}

/// Now, in signing units (10 µs since 2015-01-01); 0 on a clock set before 2015.
pub fn now_timestamp() -> u64 {
    let us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    us.saturating_sub(EPOCH_2015_S * 1_000_000) / 10
}

/// The timestamp file of a parameter file: beside it, `NAME.signing`.
pub fn timestamp_path(param_file: &Path) -> PathBuf {
    crate::atomic_file::sibling(param_file, ".signing")
}

impl Signer {
    /// A signer with no saved state (tests, or no file).
    pub fn new(key: SigningKey) -> Signer {
        Signer {
            key,
            tx: 0,
            streams: HashMap::new(),
            file: None,
            dirty: false,
            refused: 0,
            said: [false; 3],
        }
    }

    /// A signer whose timestamps are kept in `file`: read now (a missing file is a first start;
    /// an unreadable one is an error, for starting without it would re-open every replay).
    pub fn with_file(key: SigningKey, file: PathBuf) -> Result<Signer, String> {
        let mut s = Signer::new(key);
        match std::fs::read_to_string(&file) {
            Ok(text) => s.parse_state(&text).map_err(|why| {
                format!(
                    "signing timestamp file '{}' is unusable: {why} (remove it only if no \
                     frame recorded before can be replayed)",
                    file.display()
                )
            })?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(format!(
                    "cannot read signing timestamp file '{}': {e}",
                    file.display()
                ))
            }
        }
        s.file = Some(file);
        Ok(s)
    }

    fn parse_state(&mut self, text: &str) -> Result<(), String> {
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let bad = || format!("line {}: '{line}'", n + 1);
            let f: Vec<&str> = line.split_whitespace().collect();
            match f.as_slice() {
                ["tx", ts] => self.tx = ts.parse().map_err(|_| bad())?,
                ["rx", link, sys, comp, ts] => {
                    let key = (
                        link.parse().map_err(|_| bad())?,
                        sys.parse().map_err(|_| bad())?,
                        comp.parse().map_err(|_| bad())?,
                    );
                    self.streams.insert(key, ts.parse().map_err(|_| bad())?);
                }
                _ => return Err(bad()),
            }
        }
        // Frames signed after the last save and before a crash may carry timestamps beyond the
        // saved one: start a save period further on, so that ours are never reused.
        self.tx = self.tx.saturating_add(SAVE_PERIOD_UNITS);
        Ok(())
    }

    fn state_text(&self) -> String {
        let mut t = String::from(
            "# SANS MAVLink signing timestamps (10 us since 2015-01-01): ours, and the last\n\
             # accepted per link id, system id, component id. Removing it re-opens replays.\n",
        );
        t.push_str(&format!("tx {}\n", self.tx));
        let mut streams: Vec<_> = self.streams.iter().collect();
        streams.sort();
        for ((link, sys, comp), ts) in streams {
            t.push_str(&format!("rx {link} {sys} {comp} {ts}\n"));
        }
        t
    }

    /// Writes the timestamp file atomically if anything changed (a temporary file beside it,
    /// flushed, renamed over it): a crash leaves the old state or the new, never half.
    pub fn save(&mut self) -> std::io::Result<()> {
        let Some(path) = &self.file else {
            return Ok(());
        };
        if !self.dirty {
            return Ok(());
        }
        crate::atomic_file::write(path, self.state_text().as_bytes())?;
        self.dirty = false;
        Ok(())
    }

    /// Checks the signature of one received frame (its bytes as received) at `now` (signing
    /// units); a good one moves its stream's timestamp on.
    pub fn verify(&mut self, frame: &[u8], now: u64) -> Verdict {
        let signed = frame.len() > 10 + SIGNATURE_LEN && frame[0] == 0xFD && frame[2] & 0x01 != 0;
        if !signed || frame.len() > mavlink_core::consts::MAX_FRAME_SIZE {
            return Verdict::Unsigned;
        }
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.as_mut_slice()[..frame.len()].copy_from_slice(frame);
        let mut expected = [0u8; 6];
        raw.calculate_signature(&self.key.0, &mut expected);
        if expected != raw.signature_value() {
            return Verdict::BadSignature;
        }
        let ts = raw.signature_timestamp();
        let stream = (raw.signature_link_id(), raw.system_id(), raw.component_id());
        let floor = self.tx.max(now);
        let fresh = match self.streams.get(&stream) {
            Some(last) => ts > *last,
            // The spec's rule for a stream never heard: not more than a minute old.
            None => ts + NEW_STREAM_SLACK >= floor,
        };
        if !fresh {
            return Verdict::Replayed;
        }
        self.streams.insert(stream, ts);
        self.dirty = true;
        Verdict::Good
    }

    /// Whether to hand a received message to the component: with a key, every wrongly signed
    /// or replayed frame is dropped, and a write ([`is_write`]) must be signed. A refusal is
    /// counted; its text comes back the first time only.
    pub fn admit(
        &mut self,
        frame: &[u8],
        msg: &MavMessage,
        now: u64,
    ) -> Result<Verdict, (Refusal, Option<&'static str>)> {
        let refusal = match self.verify(frame, now) {
            Verdict::Good => return Ok(Verdict::Good),
            Verdict::Unsigned if !is_write(msg) => return Ok(Verdict::Unsigned),
            Verdict::Unsigned => Refusal::Unsigned,
            Verdict::BadSignature => Refusal::BadSignature,
            Verdict::Replayed => Refusal::Replayed,
        };
        self.refused += 1;
        let i = refusal as usize;
        let first = !self.said[i];
        self.said[i] = true;
        Err((refusal, first.then(|| refusal.text())))
    }

    /// One of our messages as a signed MAVLink 2 frame for link `link_id`; every frame gets a
    /// timestamp newer than the last (the clock, or one more than the last when frames come
    /// faster than 10 µs or the clock went back).
    pub fn sign(&mut self, header: MavHeader, msg: &MavMessage, link_id: u8, now: u64) -> Vec<u8> {
        self.tx = (self.tx + 1).max(now);
        self.dirty = true;
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, msg);
        *raw.signature_link_id_mut() = link_id;
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&self.tx.to_le_bytes()[..6]);
        let mut sig = [0u8; 6];
        raw.calculate_signature(&self.key.0, &mut sig);
        raw.signature_value_mut().copy_from_slice(&sig);
        raw.raw_bytes().to_vec()
    }
}

/// How often the timestamp file is written while frames flow, seconds ...
pub const SAVE_PERIOD_S: u64 = 10;
/// ... in signing units.
const SAVE_PERIOD_UNITS: u64 = SAVE_PERIOD_S * 100_000;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mavlink::dialect::sans::*;
    use crate::mavlink::frame::{encode, parse_datagram};

    fn key(b: u8) -> SigningKey {
        SigningKey([b; 32])
    }

    fn header() -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        }
    }

    fn param_set() -> MavMessage {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 0.2,
            target_system: 1,
            target_component: 1,
            param_id: "SANS_K1".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    const NOW: u64 = 40_000_000_000;

    #[test]
    fn hex_keys_parse_and_bad_ones_say_why() {
        let k = SigningKey::from_hex(&"0a".repeat(32)).unwrap();
        assert_eq!(k.0, [10; 32]);
        assert!(SigningKey::from_hex("abc")
            .unwrap_err()
            .contains("64 hexadecimal"));
        assert!(SigningKey::from_hex(&"zz".repeat(32)).is_err());
        assert_eq!(format!("{k:?}"), "SigningKey(..)");
    }

    #[test]
    fn a_frame_signed_with_our_key_is_admitted_and_decodes() {
        let mut gcs = Signer::new(key(7));
        let mut unit = Signer::new(key(7));
        let frame = gcs.sign(header(), &param_set(), 3, NOW);
        let (msgs, _) = parse_datagram(&frame);
        assert_eq!(msgs.len(), 1, "the signed frame parses");
        assert_eq!(unit.admit(&frame, &msgs[0].1, NOW), Ok(Verdict::Good));
        assert_eq!(unit.refused, 0);
    }

    #[test]
    fn unsigned_writes_are_refused_but_unsigned_reads_pass() {
        let mut unit = Signer::new(key(7));
        let w = encode(header(), &param_set());
        let (r, text) = unit.admit(&w, &param_set(), NOW).unwrap_err();
        assert_eq!(r, Refusal::Unsigned);
        assert!(text.is_some(), "said the first time");
        let (_, text) = unit.admit(&w, &param_set(), NOW).unwrap_err();
        assert!(text.is_none(), "said once only");
        assert_eq!(unit.refused, 2);
        let hb = encode(header(), &heartbeat());
        assert_eq!(unit.admit(&hb, &heartbeat(), NOW), Ok(Verdict::Unsigned));
    }

    #[test]
    fn a_wrong_key_or_a_changed_byte_is_refused_for_every_message() {
        let mut other = Signer::new(key(8));
        let mut unit = Signer::new(key(7));
        let f = other.sign(header(), &heartbeat(), 0, NOW);
        assert_eq!(
            unit.admit(&f, &heartbeat(), NOW).unwrap_err().0,
            Refusal::BadSignature
        );
        let mut gcs = Signer::new(key(7));
        let mut f = gcs.sign(header(), &param_set(), 0, NOW);
        f[12] ^= 1; // a payload byte
        assert_eq!(unit.verify(&f, NOW), Verdict::BadSignature);
    }

    #[test]
    fn replays_and_old_new_streams_are_refused() {
        let mut gcs = Signer::new(key(7));
        let mut unit = Signer::new(key(7));
        let a = gcs.sign(header(), &param_set(), 0, NOW);
        let b = gcs.sign(header(), &param_set(), 0, NOW);
        assert_eq!(unit.verify(&b, NOW), Verdict::Good);
        assert_eq!(
            unit.verify(&b, NOW),
            Verdict::Replayed,
            "the same frame again"
        );
        assert_eq!(unit.verify(&a, NOW), Verdict::Replayed, "an older one");
        // Another link id is another stream; one more than a minute old is refused.
        let mut old = Signer::new(key(7));
        let c = old.sign(header(), &param_set(), 1, NOW - 2 * NEW_STREAM_SLACK);
        assert_eq!(unit.verify(&c, NOW), Verdict::Replayed);
        let d = old.sign(header(), &param_set(), 2, NOW - 100);
        assert_eq!(unit.verify(&d, NOW), Verdict::Good);
    }

    #[test]
    fn outgoing_timestamps_increase_even_when_the_clock_stands_or_goes_back() {
        let mut unit = Signer::new(key(7));
        let ts = |f: &[u8]| {
            let n = f.len();
            let mut b = [0u8; 8];
            b[..6].copy_from_slice(&f[n - 12..n - 6]);
            (f[n - 13], u64::from_le_bytes(b))
        };
        let a = ts(&unit.sign(header(), &heartbeat(), 4, NOW));
        let b = ts(&unit.sign(header(), &heartbeat(), 4, NOW));
        let c = ts(&unit.sign(header(), &heartbeat(), 4, NOW - 1000));
        assert_eq!(a, (4, NOW));
        assert!(a.1 < b.1 && b.1 < c.1);
    }

    #[test]
    fn the_state_survives_a_restart_so_old_frames_stay_refused() {
        let dir = std::env::temp_dir().join(format!("sans-sign-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = timestamp_path(&dir.join("params.toml"));
        let _ = std::fs::remove_file(&file);
        let mut gcs = Signer::new(key(7));
        let frame = gcs.sign(header(), &param_set(), 0, NOW);
        let mut unit = Signer::with_file(key(7), file.clone()).unwrap();
        assert_eq!(unit.verify(&frame, NOW), Verdict::Good);
        let sent = unit.sign(header(), &heartbeat(), 0, NOW + 5);
        unit.save().unwrap();
        let mut again = Signer::with_file(key(7), file.clone()).unwrap();
        assert_eq!(again.verify(&frame, NOW), Verdict::Replayed);
        // Our own timestamps go on past those signed before the restart, clock or no clock.
        let next = again.sign(header(), &heartbeat(), 0, 0);
        assert!(next[next.len() - 12..next.len() - 6] != sent[sent.len() - 12..sent.len() - 6]);
        assert!(again.tx > NOW + 5);
        std::fs::write(&file, "tx twelve\n").unwrap();
        let err = Signer::with_file(key(7), file.clone()).err().unwrap();
        assert!(err.contains("line 1"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
