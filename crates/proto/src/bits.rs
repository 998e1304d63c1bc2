//! Bit-level writer and reader used by the sample codec ([`crate::samples`]).
//!
//! Bits are packed MSB-first within each byte. The reader never panics: every read past the
//! end of its input returns `None`.

/// Writes bits MSB-first into a caller-sized byte buffer.
///
/// Bits gather left-aligned in a 64-bit accumulator; a flush stores all 8 of its bytes at
/// the write position and advances by the whole bytes among them, so no flush branches on
/// the fill level. The buffer must hold the stream's bytes plus 8 ([`SLACK`]); the bytes
/// past the stream's last one are scratch.
#[derive(Debug)]
pub(crate) struct BitWriter<'a> {
    buf: &'a mut [u8],
    /// Bytes complete before the accumulator.
    pos: usize,
    /// Pending bits, left-aligned (the next bit to go out is bit 63); the rest are zero.
    acc: u64,
    /// Pending bits (at most 7 after a flush, at most 63 before one).
    nacc: u32,
}

/// Bytes a [`BitWriter`]'s buffer needs beyond the stream's own.
pub(crate) const SLACK: usize = 8;

/// Longest code [`BitWriter::put`] takes between flushes in total.
pub(crate) const PUT_BITS: u32 = 56;

impl<'a> BitWriter<'a> {
    /// A writer at the start of `buf`, which must be at least the stream's length plus
    /// [`SLACK`] bytes.
    pub(crate) fn new(buf: &'a mut [u8]) -> Self {
        Self {
            buf,
            pos: 0,
            acc: 0,
            nacc: 0,
        }
    }

    /// Appends the `n` bits of `code < 2^n` without flushing: `1 <= n` and at most
    /// [`PUT_BITS`] in all between two flushes.
    #[inline(always)]
    fn put(&mut self, code: u64, n: u32) {
        debug_assert!(n >= 1 && self.nacc + n <= 63 && (n == 64 || code >> n == 0));
        self.nacc += n;
        self.acc |= code << (64 - self.nacc);
    }

    /// Stores the accumulator and keeps only its incomplete byte.
    #[inline(always)]
    fn flush(&mut self) {
        self.buf[self.pos..self.pos + 8].copy_from_slice(&self.acc.to_be_bytes());
        let whole = self.nacc >> 3;
        self.pos += whole as usize;
        // whole <= 7, so the shift is below 64.
        self.acc <<= whole * 8;
        self.nacc &= 7;
    }

    /// Writes the low `n` bits of `value` (`n <= 56`).
    #[inline]
    pub(crate) fn write(&mut self, value: u64, n: u32) {
        debug_assert!(n <= PUT_BITS);
        if n == 0 {
            return;
        }
        self.put(value & (u64::MAX >> (64 - n)), n);
        self.flush();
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
    pub(crate) fn write_unary(&mut self, mut count: u64) {
        while count >= u64::from(PUT_BITS) {
            self.write(u64::MAX, PUT_BITS);
            count -= u64::from(PUT_BITS);
        }
        // `count` ones then a zero: (2^count - 1) << 1, at most 56 bits.
        self.write(((1u64 << count) - 1) << 1, count as u32 + 1);
    }

    /// Writes a Rice code: unary(`z >> k`) then the low `k <= 56` bits of `z`.
    pub(crate) fn write_rice(&mut self, z: u64, k: u32) {
        let q = z >> k;
        let low = z & ((1u64 << k) - 1);
        if q + 1 + u64::from(k) <= u64::from(PUT_BITS) {
            self.write((((1u64 << q) - 1) << (k + 1)) | low, q as u32 + 1 + k);
        } else {
            self.write_unary(q);
            self.write_wide(low, k);
        }
    }

    /// Writes the Rice code of `zigzag(v - base)` for every value, `G` codes between two
    /// flushes: every code must be at most `PUT_BITS / G` bits long (the caller knows the
    /// longest from the values' extremes), so the accumulator cannot overflow.
    #[inline(always)]
    pub(crate) fn write_rice_run<const G: usize>(&mut self, values: &[i32], base: i64, k: u32) {
        debug_assert!(G >= 1 && k < 64);
        let low_mask = (1u64 << k) - 1;
        let code = |v: i32| {
            let d = i64::from(v) - base;
            let z = ((d << 1) ^ (d >> 63)) as u64;
            let q = z >> k;
            (
                (((1u64 << q) - 1) << (k + 1)) | (z & low_mask),
                q as u32 + 1 + k,
            )
        };
        let mut groups = values.chunks_exact(G);
        for group in &mut groups {
            for &v in group {
                let (c, n) = code(v);
                self.put(c, n);
            }
            self.flush();
        }
        for &v in groups.remainder() {
            let (c, n) = code(v);
            self.put(c, n);
            self.flush();
        }
    }

    /// Appends prepared codes, `codes[i]` of `lens[i]` bits, `G` between two flushes: every
    /// code must be at most `PUT_BITS / G` bits long, as in
    /// [`write_rice_run`](Self::write_rice_run).
    #[inline(always)]
    pub(crate) fn write_codes<const G: usize>(&mut self, codes: &[u32], lens: &[u32]) {
        debug_assert!(G >= 1 && codes.len() == lens.len());
        let mut groups = codes.chunks_exact(G).zip(lens.chunks_exact(G));
        for (cs, ls) in &mut groups {
            for (&c, &n) in cs.iter().zip(ls) {
                self.put(u64::from(c), n);
            }
            self.flush();
        }
        let done = codes.len() - codes.len() % G;
        for (&c, &n) in codes[done..].iter().zip(&lens[done..]) {
            self.put(u64::from(c), n);
            self.flush();
        }
    }

    /// Bits written so far.
    pub(crate) fn bits(&self) -> usize {
        self.pos * 8 + self.nacc as usize
    }

    /// Pads the last byte with zero bits and returns the stream's length in bytes (the
    /// buffer's first bytes).
    pub(crate) fn finish(mut self) -> usize {
        self.flush();
        self.pos + usize::from(self.nacc > 0)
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
    use alloc::vec;
    use alloc::vec::Vec;

    /// Writes with a buffer of `bytes` plus the slack, checks the bit count and returns the
    /// stream.
    fn written(bytes: usize, f: impl FnOnce(&mut BitWriter<'_>)) -> Vec<u8> {
        let mut buf = vec![0xa5u8; bytes + SLACK];
        let mut w = BitWriter::new(&mut buf);
        f(&mut w);
        let bits = w.bits();
        let len = w.finish();
        assert_eq!(len, bits.div_ceil(8));
        buf.truncate(len);
        buf
    }

    #[test]
    fn round_trip_mixed_widths() {
        let bytes = written(128, |w| {
            w.write(0b101, 3);
            w.write_unary(0);
            w.write_unary(5);
            w.write_unary(70);
            w.write_unary(200);
            w.write_wide(0x1_2345_6789, 33);
            w.write_wide(u64::MAX, 64);
            w.write(0xff, 8);
            w.write(0, 0);
            w.write_rice(0b1011_0110, 3);
            w.write_rice((40 << 2) | 3, 2);
            w.write_rice((70 << 33) | 5, 33);
        });
        let mut r = BitReader::new(&bytes);
        assert_eq!(r.read(3), Some(0b101));
        assert_eq!(r.read_unary(1000), Some(0));
        assert_eq!(r.read_unary(1000), Some(5));
        assert_eq!(r.read_unary(1000), Some(70));
        assert_eq!(r.read_unary(1000), Some(200));
        assert_eq!(r.read(33), Some(0x1_2345_6789));
        assert_eq!(r.read(32), Some(0xffff_ffff));
        assert_eq!(r.read(32), Some(0xffff_ffff));
        assert_eq!(r.read(8), Some(0xff));
        assert_eq!(r.read_unary(100), Some(0b1_0110));
        assert_eq!(r.read(3), Some(0b110));
        let q = r.read_unary(u64::MAX).unwrap();
        assert_eq!((q << 2) | r.read(2).unwrap(), (40 << 2) | 3);
        assert_eq!(r.read_rice(33, u64::MAX), Some((70 << 33) | 5));
        assert!(r.at_clean_end());
    }

    /// The grouped run writes exactly what one `write_rice` per value writes, for every group
    /// size its length bound allows.
    #[test]
    fn rice_runs_match_single_codes_and_read_back() {
        let mut x: u64 = 99;
        for k in [0u32, 1, 3, 7, 20, 31, 33] {
            let base = -12_345i64;
            let vs: Vec<i32> = (0..300)
                .map(|i| {
                    x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                    let spread = if i % 17 == 0 { k + 3 } else { k + 1 };
                    let r = ((x >> 20) & ((1u64 << spread.min(32)) - 1)) as i64;
                    (base + r - (1i64 << spread.min(32)) / 2) as i32
                })
                .collect();
            let zs: Vec<u64> = vs
                .iter()
                .map(|&v| {
                    let d = i64::from(v) - base;
                    ((d << 1) ^ (d >> 63)) as u64
                })
                .collect();
            let longest = zs.iter().map(|&z| (z >> k) as u32 + 1 + k).max().unwrap();
            let one = written(8 * 300, |w| {
                w.write(0b10110, 5);
                for &z in &zs {
                    w.write_rice(z, k);
                }
            });
            let mut groups = 0;
            for g in [1usize, 2, 3, 4] {
                if longest as usize * g > PUT_BITS as usize {
                    continue;
                }
                groups += 1;
                let run = written(8 * 300, |w| {
                    w.write(0b10110, 5);
                    match g {
                        1 => w.write_rice_run::<1>(&vs, base, k),
                        2 => w.write_rice_run::<2>(&vs, base, k),
                        3 => w.write_rice_run::<3>(&vs, base, k),
                        _ => w.write_rice_run::<4>(&vs, base, k),
                    }
                });
                assert_eq!(run, one, "k {k} groups of {g}");
            }
            assert!(groups > 0, "k {k}: longest code {longest}");
            let mut r = BitReader::new(&one);
            let mut slow = BitReader::new(&one);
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
        let bytes = written(8, |w| w.write_rice(9 << 2, 2));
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
