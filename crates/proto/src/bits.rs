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
    /// Number of valid bits in `acc` (< 32 between calls).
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

    /// Writes the low `n` bits of `value` (`n <= 32`).
    #[inline]
    pub(crate) fn write(&mut self, value: u64, n: u32) {
        debug_assert!(n <= 32);
        if n == 0 {
            return;
        }
        let mask = (1u64 << n) - 1;
        self.acc = (self.acc << n) | (value & mask);
        self.nacc += n;
        if self.nacc >= 32 {
            self.nacc -= 32;
            let word = (self.acc >> self.nacc) as u32;
            self.bytes.extend_from_slice(&word.to_be_bytes());
            self.acc &= (1u64 << self.nacc) - 1;
        }
    }

    /// Writes up to 64 bits (split in two writes).
    #[inline]
    pub(crate) fn write_wide(&mut self, value: u64, n: u32) {
        if n > 32 {
            self.write(value >> 32, n - 32);
            self.write(value & 0xffff_ffff, 32);
        } else {
            self.write(value, n);
        }
    }

    /// Writes `count` one bits followed by a zero bit (unary code of `count`).
    #[inline]
    pub(crate) fn write_unary(&mut self, mut count: u64) {
        while count >= 31 {
            self.write(0x7fff_ffff, 31);
            count -= 31;
        }
        // `count` ones then a zero: (2^count - 1) << 1.
        self.write(((1u64 << count) - 1) << 1, count as u32 + 1);
    }

    /// Writes a Rice code: unary(`z >> k`) then the low `k` bits of `z`.
    #[inline]
    pub(crate) fn write_rice(&mut self, z: u64, k: u32) {
        let q = z >> k;
        if q + 1 + u64::from(k) <= 32 {
            let low = z & ((1u64 << k) - 1);
            let ones = ((1u64 << q) - 1) << 1;
            self.write((ones << k) | low, q as u32 + 1 + k);
        } else {
            self.write_unary(q);
            self.write_wide(z & ((1u64 << k) - 1), k);
        }
    }

    /// Pads the last byte with zero bits and returns the bytes.
    pub(crate) fn finish(mut self) -> Vec<u8> {
        while self.nacc >= 8 {
            self.nacc -= 8;
            self.bytes.push((self.acc >> self.nacc) as u8);
        }
        if self.nacc > 0 {
            self.bytes.push((self.acc << (8 - self.nacc)) as u8);
        }
        self.bytes
    }
}

/// Reads bits MSB-first from a byte slice.
#[derive(Debug)]
pub(crate) struct BitReader<'a> {
    bytes: &'a [u8],
    /// Next byte to load into `acc`.
    next: usize,
    /// Loaded bits, left-aligned (the next bit is bit 63).
    acc: u64,
    /// Valid bits in `acc`.
    nacc: u32,
}

impl<'a> BitReader<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Self {
            bytes,
            next: 0,
            acc: 0,
            nacc: 0,
        }
    }

    #[inline]
    fn refill(&mut self) {
        while self.nacc <= 56 {
            let Some(&b) = self.bytes.get(self.next) else {
                return;
            };
            self.acc |= u64::from(b) << (56 - self.nacc);
            self.nacc += 8;
            self.next += 1;
        }
    }

    #[inline]
    fn consume(&mut self, n: u32) {
        // n <= nacc <= 64
        self.acc = if n >= 64 { 0 } else { self.acc << n };
        self.nacc -= n;
    }

    /// Bits left to read.
    pub(crate) fn remaining(&self) -> usize {
        (self.bytes.len() - self.next) * 8 + self.nacc as usize
    }

    /// Reads one bit.
    #[inline]
    pub(crate) fn bit(&mut self) -> Option<bool> {
        self.read(1).map(|b| b == 1)
    }

    /// Reads `n <= 56` bits as an unsigned integer.
    #[inline]
    pub(crate) fn read(&mut self, n: u32) -> Option<u64> {
        if n == 0 {
            return Some(0);
        }
        if n > 56 {
            return None;
        }
        if self.nacc < n {
            self.refill();
            if self.nacc < n {
                return None;
            }
        }
        let v = self.acc >> (64 - n);
        self.consume(n);
        Some(v)
    }

    /// Reads a unary code (ones terminated by a zero); `None` if it exceeds `max` ones or the
    /// input ends.
    #[inline]
    pub(crate) fn read_unary(&mut self, max: u64) -> Option<u64> {
        let mut count = 0u64;
        loop {
            if self.nacc == 0 {
                self.refill();
                if self.nacc == 0 {
                    return None;
                }
            }
            let ones = self.acc.leading_ones().min(self.nacc);
            if ones < self.nacc {
                count += u64::from(ones);
                self.consume(ones + 1);
                return (count <= max).then_some(count);
            }
            count += u64::from(ones);
            self.consume(ones);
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
    pub(crate) fn at_clean_end(&mut self) -> bool {
        self.refill();
        self.remaining() < 8 && self.acc == 0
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
        w.write_rice(0b1011_0110, 3);
        w.write_rice((40 << 2) | 3, 2);
        let bytes = w.finish();
        let mut r = BitReader::new(&bytes);
        assert_eq!(r.read(3), Some(0b101));
        assert_eq!(r.read_unary(100), Some(0));
        assert_eq!(r.read_unary(100), Some(5));
        assert_eq!(r.read_unary(100), Some(70));
        assert_eq!(r.read(33), Some(0x1_2345_6789));
        assert_eq!(r.read(8), Some(0xff));
        assert_eq!(r.read_unary(100), Some(0b1_0110));
        assert_eq!(r.read(3), Some(0b110));
        let q = r.read_unary(u64::MAX).unwrap();
        assert_eq!((q << 2) | r.read(2).unwrap(), (40 << 2) | 3);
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
        assert_eq!(r.read(57), None);
        assert_eq!(r.read(8), Some(0xab));
        assert_eq!(r.bit(), None);
        assert_eq!(r.read(1), None);
    }
}
