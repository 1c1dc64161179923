//! Lines out of a byte stream, for the text formats (NMEA, TCM2, the line protocol): LF ends a
//! line (a CR before it is the decoder's to trim), a datagram ends its last line, and a line
//! longer than [`MAX_LINE`] is garbage (a baud mismatch) skipped to its end. PURE. MAVLink is
//! framed by [`crate::mavlink::frame::Framer`] instead.

/// The longest line a text format may send; past it the bytes are garbage (a baud mismatch).
pub const MAX_LINE: usize = 512;

/// One input's unfinished line between chunks of bytes.
#[derive(Debug, Default)]
pub struct LineFramer {
    partial: Vec<u8>,
    /// Inside a line that grew past [`MAX_LINE`]: skip to its end.
    overlong: bool,
}

impl LineFramer {
    /// The lines that `bytes` complete, without their LF, in order. A datagram ends its line,
    /// an overlong one too: the next datagram starts afresh. Each overlong line adds one to
    /// `malformed`, once, and gives no line.
    pub fn push(&mut self, bytes: &[u8], datagram: bool, malformed: &mut u64) -> Vec<Vec<u8>> {
        let mut lines = Vec::new();
        let mut start = 0;
        for (i, b) in bytes.iter().enumerate() {
            if *b == b'\n' {
                lines.extend(self.end_line(&bytes[start..i], malformed));
                start = i + 1;
            }
        }
        self.append(&bytes[start..], malformed);
        if datagram && (!self.partial.is_empty() || self.overlong) {
            lines.extend(self.end_line(&[], malformed));
        }
        lines
    }

    /// A new stream begins: what the old one left unfinished is dropped, not glued to the new
    /// one's first line. True when there was such a line.
    pub fn restart(&mut self) -> bool {
        let cut = !self.partial.is_empty();
        self.partial.clear();
        self.overlong = false;
        cut
    }

    fn append(&mut self, bytes: &[u8], malformed: &mut u64) {
        if self.overlong {
            return;
        }
        self.partial.extend_from_slice(bytes);
        if self.partial.len() > MAX_LINE {
            self.partial.clear();
            self.overlong = true;
            *malformed += 1;
        }
    }

    /// A line ends: `tail` completes what was held. `None` for an overlong line.
    fn end_line(&mut self, tail: &[u8], malformed: &mut u64) -> Option<Vec<u8>> {
        if std::mem::take(&mut self.overlong) {
            self.partial.clear();
            return None;
        }
        self.append(tail, malformed);
        if std::mem::take(&mut self.overlong) {
            return None;
        }
        Some(std::mem::take(&mut self.partial))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_across_chunks_datagrams_and_overlong_garbage() {
        let mut f = LineFramer::default();
        let mut bad = 0;
        assert_eq!(f.push(b"$GPG", false, &mut bad), Vec::<Vec<u8>>::new());
        assert_eq!(
            f.push(b"GA\r\nA\nB", false, &mut bad),
            [b"$GPGGA\r".to_vec(), b"A".to_vec()]
        );
        // A datagram ends what it holds, the line held before it included.
        assert_eq!(f.push(b"C", true, &mut bad), [b"BC".to_vec()]);
        // 600 bytes with no LF: counted once, skipped to the LF, the next line whole.
        let garbage = vec![b'x'; 600];
        assert!(f.push(&garbage, false, &mut bad).is_empty());
        assert!(f.push(&garbage, false, &mut bad).is_empty());
        assert_eq!(f.push(b"yy\nOK\n", false, &mut bad), [b"OK".to_vec()]);
        assert_eq!(bad, 1);
        // A line that goes past the limit in the chunk that ends it.
        let mut long = vec![b'z'; MAX_LINE + 1];
        long.push(b'\n');
        assert!(f.push(&long, false, &mut bad).is_empty());
        assert_eq!(bad, 2);
        // Exactly the limit is still a line.
        let mut limit = vec![b'w'; MAX_LINE];
        limit.push(b'\n');
        assert_eq!(f.push(&limit, false, &mut bad).len(), 1);
        assert_eq!(bad, 2);
        assert!(!f.restart());
        f.push(b"half", false, &mut bad);
        assert!(f.restart());
        assert_eq!(f.push(b"new\n", false, &mut bad), [b"new".to_vec()]);
    }
}
