//! CSV line endings: a reader that turns CRLF into LF, so the `csv` crate's line numbers
//! are the file's. With CRLF endings (as Excel writes) `csv` reports a record one line
//! early; every CSV reader of the CLI reads through [`LfLines`] so an error names the
//! line an editor shows.

use std::io::Read;

/// Wraps a reader; every `\r` directly before a `\n` is dropped, any other byte passes.
pub struct LfLines<R> {
    inner: R,
    buf: Box<[u8]>,
    pos: usize,
    len: usize,
}

impl<R: Read> LfLines<R> {
    pub fn new(inner: R) -> Self {
        LfLines {
            inner,
            buf: vec![0u8; 8192].into_boxed_slice(),
            pos: 0,
            len: 0,
        }
    }
}

impl<R: Read> Read for LfLines<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        let mut w = 0;
        while w < out.len() {
            if self.pos == self.len {
                if w > 0 {
                    break;
                }
                self.pos = 0;
                self.len = self.inner.read(&mut self.buf)?;
                if self.len == 0 {
                    return Ok(0);
                }
            }
            let b = self.buf[self.pos];
            if b == b'\r' {
                if self.pos + 1 == self.len {
                    // The CR ends the buffer: move it to the front and read what follows.
                    self.buf[0] = b'\r';
                    let n = self.inner.read(&mut self.buf[1..])?;
                    self.pos = 0;
                    self.len = 1 + n;
                }
                if self.pos + 1 < self.len && self.buf[self.pos + 1] == b'\n' {
                    self.pos += 1;
                    continue;
                }
            }
            out[w] = b;
            w += 1;
            self.pos += 1;
        }
        Ok(w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reader that hands out at most `chunk` bytes per call, to cross chunk boundaries.
    struct Chunked<'a>(&'a [u8], usize);
    impl Read for Chunked<'_> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let n = self.0.len().min(self.1).min(buf.len());
            buf[..n].copy_from_slice(&self.0[..n]);
            self.0 = &self.0[n..];
            Ok(n)
        }
    }

    fn through(input: &[u8], chunk: usize, buf: usize) -> Vec<u8> {
        let mut r = LfLines::new(Chunked(input, chunk));
        let mut out = Vec::new();
        let mut b = vec![0u8; buf];
        for _ in 0..10_000 {
            let n = r.read(&mut b).unwrap();
            if n == 0 {
                return out;
            }
            out.extend_from_slice(&b[..n]);
        }
        panic!("no end");
    }

    #[test]
    fn crlf_becomes_lf_and_other_bytes_pass_at_any_chunking() {
        let input = b"a,b\r\n1,2\r\n\r\nx\ry\r\r\n\r";
        let want = b"a,b\n1,2\n\nx\ry\r\n\r".to_vec();
        for chunk in 1..=input.len() {
            for buf in [1, 2, 3, 7, 64] {
                assert_eq!(through(input, chunk, buf), want, "chunk {chunk} buf {buf}");
            }
        }
    }
}
