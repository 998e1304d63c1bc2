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

    /// Writes the Rice code of every value of `zs` with parameter `k`, as repeated
    /// [`write_rice`](Self::write_rice) calls would, keeping the bit accumulator in
    /// registers across the run.
    #[inline]
    pub(crate) fn write_rice_run(&mut self, zs: impl Iterator<Item = u64>, k: u32) {
        let low_mask = (1u64 << k) - 1;
        let mut acc = self.acc;
        let mut nacc = self.nacc;
        for z in zs {
            let q = z >> k;
            if q + 1 + u64::from(k) <= 32 {
                // q ones, a zero, then the low k bits: at most 32 bits, so with fewer than
                // 32 pending the accumulator cannot overflow.
                let len = q as u32 + 1 + k;
                let code = ((((1u64 << q) - 1) << 1) << k) | (z & low_mask);
                acc = (acc << len) | code;
                nacc += len;
                if nacc >= 32 {
                    nacc -= 32;
                    let word = (acc >> nacc) as u32;
                    self.bytes.extend_from_slice(&word.to_be_bytes());
                    acc &= (1u64 << nacc) - 1;
                }
            } else {
                self.acc = acc;
                self.nacc = nacc;
                self.write_rice(z, k);
                acc = self.acc;
                nacc = self.nacc;
            }
        }
        self.acc = acc;
        self.nacc = nacc;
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
        if self.nacc <= 56 {
            if let Some(chunk) = self.bytes.get(self.next..self.next + 8) {
                // The same bytes the loop below would load, in one 8-byte read.
                let mut word = [0u8; 8];
                word.copy_from_slice(chunk);
                let loaded = (64 - self.nacc) / 8;
                let bits = self.nacc + loaded * 8;
                let mut v = u64::from_be_bytes(word) >> self.nacc;
                if bits < 64 {
                    v &= !(u64::MAX >> bits);
                }
                self.acc |= v;
                self.nacc = bits;
                self.next += loaded as usize;
                return;
            }
        }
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

    /// Reads a Rice code with parameter `k <= 56`: unary `q` (`None` past `max_q` ones, as
    /// [`read_unary`](Self::read_unary)) then `k` low bits; returns `(q << k) | low`.
    #[inline]
    pub(crate) fn read_rice(&mut self, k: u32, max_q: u64) -> Option<u64> {
        let mut ones = self.acc.leading_ones();
        if ones + 1 + k > self.nacc && self.nacc <= 56 {
            self.refill();
            ones = self.acc.leading_ones();
        }
        if ones + 1 + k <= self.nacc {
            // The whole code is loaded.
            let q = u64::from(ones);
            if q > max_q {
                return None;
            }
            self.consume(ones + 1);
            let low = if k == 0 { 0 } else { self.acc >> (64 - k) };
            self.consume(k);
            return Some((q << k) | low);
        }
        let q = self.read_unary(max_q)?;
        let low = self.read(k)?;
        Some((q << k) | low)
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
    fn rice_runs_match_single_codes_and_read_back() {
        let mut x: u64 = 99;
        for k in [0u32, 1, 3, 7, 20, 31, 33] {
            let zs: Vec<u64> = (0..300)
                .map(|i| {
                    x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                    let spread = if i % 17 == 0 { k + 12 } else { k + 2 };
                    (x >> 20) & ((1u64 << spread.min(33)) - 1)
                })
                .collect();
            let mut one = BitWriter::default();
            let mut run = BitWriter::default();
            one.write(0b10110, 5);
            run.write(0b10110, 5);
            for &z in &zs {
                one.write_rice(z, k);
            }
            run.write_rice_run(zs.iter().copied(), k);
            let bytes = one.finish();
            assert_eq!(run.finish(), bytes, "k {k}");
            let mut r = BitReader::new(&bytes);
            let mut slow = BitReader::new(&bytes);
            assert_eq!(r.read(5), Some(0b10110));
            assert_eq!(slow.read(5), Some(0b10110));
            for &z in &zs {
                assert_eq!(r.read_rice(k, u64::MAX), Some(z));
                let q = slow.read_unary(u64::MAX).unwrap();
                assert_eq!((q << k) | slow.read(k).unwrap(), z);
                assert_eq!(r.remaining(), slow.remaining());
            }
            assert!(r.at_clean_end());
        }
        // A unary part over the limit is refused by both paths.
        let mut w = BitWriter::default();
        w.write_rice(9 << 2, 2);
        let bytes = w.finish();
        assert_eq!(BitReader::new(&bytes).read_rice(2, 8), None);
        assert_eq!(BitReader::new(&bytes).read_rice(2, 9), Some(9 << 2));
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
