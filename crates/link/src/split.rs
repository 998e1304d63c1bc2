//! Splitting a serial byte stream into frames at `0x00` delimiters, sans-IO. Each frame is
//! the bytes up to and including a `0x00`; a lone `0x00` (an empty chunk, e.g. a leading
//! resynchronising delimiter) is skipped. A chunk longer than the bound is dropped whole and
//! counted: the splitter discards up to the next `0x00` and never buffers more than
//! `max_frame` bytes. Any input is accepted without panicking.

use std::collections::VecDeque;

use bytes::{Bytes, BytesMut};

/// Stream-to-frames splitter.
#[derive(Clone, Debug)]
pub struct FrameSplitter {
    buf: BytesMut,
    max_frame: usize,
    discarding: bool,
    oversize: u64,
    empty: u64,
}

impl FrameSplitter {
    /// A splitter passing frames of at most `max_frame` bytes (delimiter included).
    pub fn new(max_frame: usize) -> Self {
        FrameSplitter {
            buf: BytesMut::with_capacity(max_frame),
            max_frame: max_frame.max(1),
            discarding: false,
            oversize: 0,
            empty: 0,
        }
    }

    /// Chunks dropped for exceeding the bound.
    pub fn oversize(&self) -> u64 {
        self.oversize
    }

    /// Lone delimiters skipped.
    pub fn empty(&self) -> u64 {
        self.empty
    }

    /// Bytes buffered towards the next frame.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Feed bytes; complete frames are appended to `out`.
    pub fn push(&mut self, mut data: &[u8], out: &mut VecDeque<Bytes>) {
        while !data.is_empty() {
            let zero = data.iter().position(|&b| b == 0);
            let (take, ends) = match zero {
                Some(i) => (i + 1, true),
                None => (data.len(), false),
            };
            let part = &data[..take];
            data = &data[take..];
            if self.discarding {
                if ends {
                    self.discarding = false;
                }
                continue;
            }
            if self.buf.len() + part.len() > self.max_frame {
                self.buf.clear();
                self.oversize += 1;
                self.discarding = !ends;
                continue;
            }
            self.buf.extend_from_slice(part);
            if ends {
                let frame = self.buf.split().freeze();
                if frame.len() == 1 {
                    self.empty += 1;
                } else {
                    out.push_back(frame);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn split_all(s: &mut FrameSplitter, data: &[u8]) -> Vec<Vec<u8>> {
        let mut out = VecDeque::new();
        s.push(data, &mut out);
        out.into_iter().map(|b| b.to_vec()).collect()
    }

    #[test]
    fn splits_at_zero_keeping_the_delimiter() {
        let mut s = FrameSplitter::new(16);
        assert_eq!(
            split_all(&mut s, b"\0ab\0cde\0\0f"),
            vec![b"ab\0".to_vec(), b"cde\0".to_vec()]
        );
        assert_eq!(s.empty(), 2);
        assert_eq!(split_all(&mut s, b"g\0"), vec![b"fg\0".to_vec()]);
    }

    #[test]
    fn oversize_dropped_and_counted_then_resync() {
        let mut s = FrameSplitter::new(4);
        let mut data = vec![1u8; 10];
        data.extend_from_slice(b"\0ok\0");
        assert_eq!(split_all(&mut s, &data), vec![b"ok\0".to_vec()]);
        assert_eq!(s.oversize(), 1);
        // Exactly at the bound passes; one over does not.
        assert_eq!(split_all(&mut s, b"abc\0"), vec![b"abc\0".to_vec()]);
        assert!(split_all(&mut s, b"abcd\0").is_empty());
        assert_eq!(s.oversize(), 2);
    }

    #[test]
    fn random_chunking_and_garbage_bounded() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let frames: Vec<Vec<u8>> = (0..100)
            .map(|i| {
                let mut f: Vec<u8> = (0..rng.gen_range(1..40))
                    .map(|_| rng.gen_range(1..=255))
                    .collect();
                f.push(0);
                let _ = i;
                f
            })
            .collect();
        let stream: Vec<u8> = frames.concat();
        for _ in 0..50 {
            let mut s = FrameSplitter::new(64);
            let mut out = VecDeque::new();
            let mut at = 0;
            while at < stream.len() {
                let n = rng.gen_range(1..30).min(stream.len() - at);
                s.push(&stream[at..at + n], &mut out);
                at += n;
            }
            let got: Vec<Vec<u8>> = out.into_iter().map(|b| b.to_vec()).collect();
            assert_eq!(got, frames);
        }
        let mut s = FrameSplitter::new(64);
        let mut out = VecDeque::new();
        for _ in 0..200 {
            let junk: Vec<u8> = (0..rng.gen_range(0..500)).map(|_| rng.gen()).collect();
            s.push(&junk, &mut out);
            assert!(s.buffered() <= 64);
            assert!(out.iter().all(|f| f.len() <= 64 && f.last() == Some(&0)));
        }
    }
}
