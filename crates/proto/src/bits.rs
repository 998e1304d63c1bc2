//! Bit-level writer and reader used by the sample codec ([`crate::samples`]).
//!
//! Bits are packed MSB-first within each byte. The reader never panics: every read past the
//! end of its input returns `None`.

use alloc::vec::Vec;

/// Appends bits MSB-first to a byte vector.
#[derive(Debug, Default)]
pub(crate) struct BitWriter {
    bytes: Vec<u8>,
    /// Bits not yet flushed, right-aligned.
    acc: u64,
    /// Number of valid bits in `acc` (always < 8 between calls).
    nacc: u32,
}

impl BitWriter {
    pub(crate) fn with_capacity(bytes: usize) -> Self {
        Self {
            bytes: Vec::with_capacity(bytes),
            acc: 0,
            nacc: 0,
        }
    }

    /// Writes the low `n` bits of `value` (`n <= 56`).
    pub(crate) fn write(&mut self, value: u64, n: u32) {
        debug_assert!(n <= 56);
        if n == 0 {
            return;
        }
        let mask = (1u64 << n) - 1;
        self.acc = (self.acc << n) | (value & mask);
        self.nacc += n;
        while self.nacc >= 8 {
            self.nacc -= 8;
            self.bytes.push((self.acc >> self.nacc) as u8);
        }
        self.acc &= (1u64 << self.nacc) - 1;
    }

    /// Writes up to 64 bits (split in two writes).
    pub(crate) fn write_wide(&mut self, value: u64, n: u32) {
        if n > 32 {
            self.write(value >> 32, n - 32);
            self.write(value & 0xffff_ffff, 32);
        } else {
            self.write(value, n);
        }
    }

    /// Writes `count` one bits followed by a zero bit (unary code of `count`).
    pub(crate) fn write_unary(&mut self, mut count: u64) {
        while count >= 32 {
            self.write(0xffff_ffff, 32);
            count -= 32;
        }
        // `count` ones then a zero: (2^count - 1) << 1.
        self.write(((1u64 << count) - 1) << 1, count as u32 + 1);
    }

    /// Pads the last byte with zero bits and returns the bytes.
    pub(crate) fn finish(mut self) -> Vec<u8> {
        if self.nacc > 0 {
            let pad = 8 - self.nacc;
            self.write(0, pad);
        }
        self.bytes
    }
}

/// Reads bits MSB-first from a byte slice.
#[derive(Debug)]
pub(crate) struct BitReader<'a> {
    bytes: &'a [u8],
    /// Position in bits.
    pos: usize,
}

impl<'a> BitReader<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, pos: 0 }
    }

    /// Bits left to read.
    pub(crate) fn remaining(&self) -> usize {
        self.bytes.len() * 8 - self.pos
    }

    /// Reads one bit.
    pub(crate) fn bit(&mut self) -> Option<bool> {
        let byte = *self.bytes.get(self.pos / 8)?;
        let bit = (byte >> (7 - (self.pos % 8))) & 1;
        self.pos += 1;
        Some(bit == 1)
    }

    /// Reads `n <= 64` bits as an unsigned integer.
    pub(crate) fn read(&mut self, n: u32) -> Option<u64> {
        if n as usize > self.remaining() || n > 64 {
            return None;
        }
        let mut value = 0u64;
        let mut left = n;
        while left > 0 {
            let byte = self.bytes[self.pos / 8];
            let offset = (self.pos % 8) as u32;
            let avail = 8 - offset;
            let take = avail.min(left);
            let chunk = (u64::from(byte) >> (avail - take)) & ((1u64 << take) - 1);
            value = (value << take) | chunk;
            self.pos += take as usize;
            left -= take;
        }
        Some(value)
    }

    /// Reads a unary code (ones terminated by a zero); `None` if it exceeds `max` ones or the
    /// input ends.
    pub(crate) fn read_unary(&mut self, max: u64) -> Option<u64> {
        let mut count = 0u64;
        loop {
            // Fast path: look at the rest of the current byte.
            let byte = *self.bytes.get(self.pos / 8)?;
            let offset = (self.pos % 8) as u32;
            let rest = (byte << offset) as u32; // remaining bits at the top of a byte
            let ones = (rest << 24).leading_ones().min(8 - offset);
            if ones < 8 - offset {
                count += u64::from(ones);
                self.pos += ones as usize + 1; // the ones and the terminating zero
                return (count <= max).then_some(count);
            }
            count += u64::from(ones);
            self.pos += ones as usize;
            if count > max {
                return None;
            }
        }
    }

    /// Reads zero bits up to and including the next one bit; returns the number of zeros, or
    /// `None` if it exceeds `max` or the input ends.
    pub(crate) fn read_unary_zeros(&mut self, max: u32) -> Option<u32> {
        let mut zeros = 0;
        while !self.bit()? {
            zeros += 1;
            if zeros > max {
                return None;
            }
        }
        Some(zeros)
    }

    /// True when the unread bits are fewer than 8 and all zero (canonical padding).
    pub(crate) fn at_clean_end(&self) -> bool {
        let rem = self.remaining();
        if rem >= 8 {
            return false;
        }
        if rem == 0 {
            return true;
        }
        let last = self.bytes[self.bytes.len() - 1];
        last & ((1u8 << rem) - 1) == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_mixed_widths() {
        let mut w = BitWriter::default();
        w.write(0b101, 3);
        w.write_unary(0);
        w.write_unary(5);
        w.write_unary(70);
        w.write_wide(0x1_2345_6789, 33);
        w.write(0xff, 8);
        let bytes = w.finish();
        let mut r = BitReader::new(&bytes);
        assert_eq!(r.read(3), Some(0b101));
        assert_eq!(r.read_unary(100), Some(0));
        assert_eq!(r.read_unary(100), Some(5));
        assert_eq!(r.read_unary(100), Some(70));
        assert_eq!(r.read(33), Some(0x1_2345_6789));
        assert_eq!(r.read(8), Some(0xff));
        assert!(r.at_clean_end());
    }

    #[test]
    fn reader_never_reads_past_end() {
        let mut r = BitReader::new(&[0xff, 0xff]);
        assert_eq!(r.read_unary(1000), None);
        let mut r = BitReader::new(&[0xff]);
        assert_eq!(r.read_unary(3), None);
        let mut r = BitReader::new(&[0xab]);
        assert_eq!(r.read(9), None);
        assert_eq!(r.read(8), Some(0xab));
        assert_eq!(r.bit(), None);
        assert_eq!(r.read(1), None);
    }
}
