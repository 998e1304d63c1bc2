//! Streaming frame decoder for byte-stream media (serial).
//!
//! [`FrameDecoder`] splits a byte stream at `0x00`, resynchronises after garbage at the next
//! delimiter, discards (and counts) frames longer than [`MAX_FRAME_LEN`] and never buffers more:
//! its buffer is allocated once. Every outcome is counted in [`DecoderStats`].

use alloc::vec::Vec;

use crate::frame::{decode_block, DecodeError, FRAME_DELIMITER, MAX_FRAME_LEN};
use crate::message::Frame;

/// Counters of a [`FrameDecoder`], by outcome. Empty frames (back-to-back delimiters) are
/// idle fill, counted apart and not as errors.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecoderStats {
    pub frames: u64,
    pub empty: u64,
    pub oversize: u64,
    pub cobs: u64,
    pub too_short: u64,
    pub crc: u64,
    pub version: u64,
    pub malformed: u64,
    pub bounds: u64,
    /// Bytes that belonged to a rejected frame (delimiters excluded).
    pub bytes_discarded: u64,
}

impl DecoderStats {
    /// All rejected frames (every error kind).
    pub fn errors(&self) -> u64 {
        self.oversize
            + self.cobs
            + self.too_short
            + self.crc
            + self.version
            + self.malformed
            + self.bounds
    }

    fn count(&mut self, err: &DecodeError) {
        match err {
            DecodeError::Empty => self.empty += 1,
            DecodeError::Oversize => self.oversize += 1,
            DecodeError::Cobs(_) => self.cobs += 1,
            DecodeError::TooShort(_) => self.too_short += 1,
            DecodeError::Crc { .. } => self.crc += 1,
            DecodeError::UnsupportedVersion(_) => self.version += 1,
            DecodeError::Malformed(_) | DecodeError::TrailingBytes => self.malformed += 1,
            DecodeError::BoundExceeded { .. } => self.bounds += 1,
        }
    }
}

/// Streaming decoder for byte-stream media (serial).
///
/// Feed bytes with [`push`](Self::push) (an iterator of results) or
/// [`push_byte`](Self::push_byte). Frames end at `0x00`; an error ends at the same delimiter,
/// so the decoder is back in sync at the next frame. Its buffer is allocated once with
/// [`MAX_FRAME_LEN`] bytes and never grows. Empty frames (repeated delimiters) are skipped, so
/// writers may send a `0x00` before each frame to flush line noise.
#[derive(Debug)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    /// Inside an oversize frame: drop bytes until the next delimiter.
    discarding: bool,
    discarded: u64,
    stats: DecoderStats,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    pub fn new() -> Self {
        Self {
            buf: Vec::with_capacity(MAX_FRAME_LEN),
            discarding: false,
            discarded: 0,
            stats: DecoderStats::default(),
        }
    }

    /// Counters since creation.
    pub fn stats(&self) -> &DecoderStats {
        &self.stats
    }

    /// Bytes of the current, unfinished frame.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Capacity of the internal buffer (constant: [`MAX_FRAME_LEN`]).
    pub fn capacity(&self) -> usize {
        self.buf.capacity()
    }

    /// Drops any partial frame (e.g. after the link reconnects).
    pub fn reset(&mut self) {
        self.buf.clear();
        self.discarding = false;
        self.discarded = 0;
    }

    /// Feeds one byte; returns a result when it completes a frame.
    pub fn push_byte(&mut self, byte: u8) -> Option<Result<Frame, DecodeError>> {
        if byte == FRAME_DELIMITER {
            self.end_frame()
        } else {
            self.absorb(&[byte]);
            None
        }
    }

    /// Appends delimiter-free bytes to the current frame, or drops them once it is oversize.
    fn absorb(&mut self, chunk: &[u8]) {
        if self.discarding {
            self.discarded += chunk.len() as u64;
        } else if self.buf.len() + chunk.len() > MAX_FRAME_LEN - 1 {
            // The frame cannot be legal any more: drop it until the delimiter.
            self.discarding = true;
            self.discarded = (self.buf.len() + chunk.len()) as u64;
            self.buf.clear();
        } else {
            self.buf.extend_from_slice(chunk);
        }
    }

    /// Handles a delimiter: decodes the buffered frame, if any.
    fn end_frame(&mut self) -> Option<Result<Frame, DecodeError>> {
        if self.discarding {
            self.discarding = false;
            self.stats.oversize += 1;
            self.stats.bytes_discarded += core::mem::take(&mut self.discarded);
            return Some(Err(DecodeError::Oversize));
        }
        if self.buf.is_empty() {
            self.stats.empty += 1;
            return None;
        }
        let result = decode_block(&mut self.buf);
        match &result {
            Ok(_) => self.stats.frames += 1,
            Err(e) => {
                self.stats.count(e);
                self.stats.bytes_discarded += self.buf.len() as u64;
            }
        }
        self.buf.clear();
        Some(result)
    }

    /// Feeds bytes; the iterator yields one result per completed frame. Bytes are consumed
    /// as the iterator advances: drain it (bytes left when it is dropped are not consumed,
    /// see [`Frames::remaining`]).
    pub fn push<'a>(&'a mut self, data: &'a [u8]) -> Frames<'a> {
        Frames {
            decoder: self,
            data,
        }
    }
}

/// Results of [`FrameDecoder::push`].
#[derive(Debug)]
pub struct Frames<'a> {
    decoder: &'a mut FrameDecoder,
    data: &'a [u8],
}

impl Frames<'_> {
    /// Input not yet consumed.
    pub fn remaining(&self) -> &[u8] {
        self.data
    }
}

impl Iterator for Frames<'_> {
    type Item = Result<Frame, DecodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.data.is_empty() {
            match self.data.iter().position(|&b| b == FRAME_DELIMITER) {
                None => {
                    self.decoder.absorb(self.data);
                    self.data = &[];
                }
                Some(end) => {
                    self.decoder.absorb(&self.data[..end]);
                    self.data = &self.data[end + 1..];
                    if let Some(result) = self.decoder.end_frame() {
                        return Some(result);
                    }
                }
            }
        }
        None
    }
}
