//! VectorNav VN-100 ASCII asynchronous output: a streaming, sans-IO parser for `$VNIMU` lines.
//!
//! Format handled (VN-100 user manual, "IMU Measurements", async type VNIMU):
//! `$VNIMU,MagX,MagY,MagZ,AccelX,AccelY,AccelZ,GyroX,GyroY,GyroZ,Temp,Pressure*CS\r\n`
//! with uncompensated magnetic field (gauss), acceleration (m/s²), angular rate (rad/s,
//! converted here to deg/s), temperature (°C) and pressure (kPa). `CS` is either two hex
//! digits, the 8-bit XOR of every byte between `$` and `*`, or four hex digits, the 16-bit
//! CRC VectorNav uses (CRC-16-CCITT, polynomial 0x1021, initial value 0: CRC-16/XMODEM).
//! `$VNERR,<code>` device error messages are reported as [`VnError::Device`]; any other
//! well-formed message type is ignored and counted.
//!
//! Panic-freedom contract: [`VnParser`] accepts any byte sequence in any chunking. It
//! buffers at most [`MAX_LINE`] bytes, resynchronises on every `$`, and reports every
//! malformed line as a [`VnError`] value.

use crate::Sample;

/// Longest line accepted between `$` and the line end (a VNIMU line is ≈ 110 bytes).
pub const MAX_LINE: usize = 256;

/// Number of data fields of a VNIMU message.
pub const VNIMU_FIELDS: usize = 11;

/// One parsed VNIMU message, gyro converted to deg/s.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VnImu {
    /// Uncompensated magnetic field, gauss.
    pub mag_gauss: [f64; 3],
    /// Uncompensated acceleration, m/s².
    pub accel: [f64; 3],
    /// Uncompensated angular rate, deg/s (the device sends rad/s).
    pub gyro_deg_s: [f64; 3],
    /// Temperature, °C.
    pub temp_c: f64,
    /// Pressure, kPa.
    pub pressure_kpa: f64,
}

impl VnImu {
    /// The sample at host time `t` seconds.
    pub fn to_sample(&self, t: f64) -> Sample {
        Sample {
            t,
            accel: self.accel,
            gyro: self.gyro_deg_s,
            temp_c: self.temp_c,
        }
    }
}

/// A malformed or unusable line.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum VnError {
    /// A new `$` arrived before the previous line ended.
    #[error("line cut short by a new '$'")]
    Truncated,
    /// More than [`MAX_LINE`] bytes without a line end; skipped up to the next `$`.
    #[error("line longer than {MAX_LINE} bytes")]
    LineTooLong,
    /// No `*` checksum separator.
    #[error("no '*' checksum")]
    MissingChecksum,
    /// The checksum is not 2 or 4 hex digits.
    #[error("checksum is not 2 or 4 hex digits")]
    ChecksumFormat,
    /// Checksum mismatch.
    #[error("checksum mismatch: line says {received:#x}, computed {computed:#x}")]
    Checksum {
        /// The value in the line.
        received: u16,
        /// The value computed over the line.
        computed: u16,
    },
    /// Bytes outside printable ASCII.
    #[error("non-ASCII bytes in line")]
    NotAscii,
    /// Wrong number of data fields.
    #[error("VNIMU with {got} fields, expected {VNIMU_FIELDS}")]
    FieldCount {
        /// Fields found.
        got: usize,
    },
    /// A field that is not a finite decimal number (index 0 = MagX).
    #[error("VNIMU field {index} is not a finite number")]
    NonNumeric {
        /// Zero-based data field index.
        index: usize,
    },
    /// The device reported `$VNERR,<code>`.
    #[error("device error {0}")]
    Device(String),
}

/// What the parser has seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct VnStats {
    /// VNIMU lines parsed.
    pub parsed: u64,
    /// Well-formed lines of other message types, ignored.
    pub ignored: u64,
    /// Lines rejected with an error (all [`VnError`] kinds).
    pub errors: u64,
    /// Of those, checksum mismatches.
    pub checksum_errors: u64,
    /// Bytes outside any line (before a `$`), excluding line ends.
    pub garbage_bytes: u64,
}

/// 8-bit XOR checksum of the bytes between `$` and `*`.
pub fn checksum8(body: &[u8]) -> u8 {
    body.iter().fold(0, |a, b| a ^ b)
}

/// VectorNav 16-bit CRC (CRC-16-CCITT, poly 0x1021, init 0, no reflection).
pub fn crc16(body: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    for &b in body {
        crc ^= (b as u16) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// Render a VNIMU line (with `\r\n`) the way the device does, with the 8-bit checksum.
/// Used by tests and by anything that emulates a VN-100.
pub fn format_vnimu(m: &VnImu) -> String {
    let g = m.gyro_deg_s.map(f64::to_radians);
    let body = format!(
        "VNIMU,{:+08.4},{:+08.4},{:+08.4},{:+07.3},{:+07.3},{:+07.3},{:+010.6},{:+010.6},{:+010.6},{:+05.1},{:+08.3}",
        m.mag_gauss[0], m.mag_gauss[1], m.mag_gauss[2],
        m.accel[0], m.accel[1], m.accel[2],
        g[0], g[1], g[2],
        m.temp_c, m.pressure_kpa
    );
    format!("${body}*{:02X}\r\n", checksum8(body.as_bytes()))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    /// Outside a line: waiting for `$`.
    Idle,
    /// Inside a line, buffering.
    Line,
    /// Skipping an over-long line until `$` or a line end.
    Discard,
}

/// Streaming line parser: feed bytes, get results.
#[derive(Clone, Debug)]
pub struct VnParser {
    buf: Vec<u8>,
    state: State,
    stats: VnStats,
}

impl Default for VnParser {
    fn default() -> Self {
        Self::new()
    }
}

fn hex_value(s: &[u8]) -> Option<u16> {
    let mut v: u16 = 0;
    for &c in s {
        let d = (c as char).to_digit(16)?;
        v = (v << 4) | d as u16;
    }
    Some(v)
}

/// Parse one line body: the bytes after `$` and before the line end.
pub fn parse_line(line: &[u8]) -> Result<Option<VnImu>, VnError> {
    if !line.iter().all(|b| (0x20..0x7f).contains(b)) {
        return Err(VnError::NotAscii);
    }
    let star = line
        .iter()
        .rposition(|&b| b == b'*')
        .ok_or(VnError::MissingChecksum)?;
    let (body, cs) = (&line[..star], &line[star + 1..]);
    let received = match cs.len() {
        2 | 4 => hex_value(cs).ok_or(VnError::ChecksumFormat)?,
        _ => return Err(VnError::ChecksumFormat),
    };
    let computed = if cs.len() == 2 {
        checksum8(body) as u16
    } else {
        crc16(body)
    };
    if received != computed {
        return Err(VnError::Checksum { received, computed });
    }
    // ASCII was checked above, so this cannot fail; map defensively anyway.
    let text = core::str::from_utf8(body).map_err(|_| VnError::NotAscii)?;
    let mut fields = text.split(',');
    let kind = fields.next().unwrap_or("");
    match kind {
        "VNIMU" => {}
        "VNERR" => return Err(VnError::Device(fields.collect::<Vec<_>>().join(","))),
        _ => return Ok(None),
    }
    let values: Vec<&str> = fields.collect();
    if values.len() != VNIMU_FIELDS {
        return Err(VnError::FieldCount { got: values.len() });
    }
    let mut v = [0.0f64; VNIMU_FIELDS];
    for (index, (slot, s)) in v.iter_mut().zip(values.iter()).enumerate() {
        let x: f64 = s
            .trim()
            .parse()
            .map_err(|_| VnError::NonNumeric { index })?;
        if !x.is_finite() {
            return Err(VnError::NonNumeric { index });
        }
        *slot = x;
    }
    Ok(Some(VnImu {
        mag_gauss: [v[0], v[1], v[2]],
        accel: [v[3], v[4], v[5]],
        gyro_deg_s: [v[6].to_degrees(), v[7].to_degrees(), v[8].to_degrees()],
        temp_c: v[9],
        pressure_kpa: v[10],
    }))
}

impl VnParser {
    /// A parser waiting for the first `$`.
    pub fn new() -> Self {
        VnParser {
            buf: Vec::with_capacity(MAX_LINE),
            state: State::Idle,
            stats: VnStats::default(),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> VnStats {
        self.stats
    }

    fn finish(&mut self) -> Option<Result<VnImu, VnError>> {
        let r = parse_line(&self.buf);
        self.buf.clear();
        self.state = State::Idle;
        match r {
            Ok(Some(m)) => {
                self.stats.parsed += 1;
                Some(Ok(m))
            }
            Ok(None) => {
                self.stats.ignored += 1;
                None
            }
            Err(e) => Some(Err(self.count(e))),
        }
    }

    fn count(&mut self, e: VnError) -> VnError {
        self.stats.errors += 1;
        if matches!(e, VnError::Checksum { .. }) {
            self.stats.checksum_errors += 1;
        }
        e
    }

    /// Feed one byte; a completed line yields a result.
    pub fn push(&mut self, byte: u8) -> Option<Result<VnImu, VnError>> {
        let is_end = byte == b'\r' || byte == b'\n';
        match self.state {
            State::Idle => {
                if byte == b'$' {
                    self.buf.clear();
                    self.state = State::Line;
                } else if !is_end {
                    self.stats.garbage_bytes += 1;
                }
                None
            }
            State::Line => {
                if byte == b'$' {
                    self.buf.clear();
                    Some(Err(self.count(VnError::Truncated)))
                } else if is_end {
                    self.finish()
                } else if self.buf.len() >= MAX_LINE {
                    self.buf.clear();
                    self.state = State::Discard;
                    Some(Err(self.count(VnError::LineTooLong)))
                } else {
                    self.buf.push(byte);
                    None
                }
            }
            State::Discard => {
                if byte == b'$' {
                    self.buf.clear();
                    self.state = State::Line;
                } else if is_end {
                    self.state = State::Idle;
                }
                None
            }
        }
    }

    /// Feed a chunk; results are appended to `out` in order.
    pub fn feed(&mut self, bytes: &[u8], out: &mut Vec<Result<VnImu, VnError>>) {
        out.extend(bytes.iter().filter_map(|&b| self.push(b)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A line as a VN-100 sends it (published in VectorNav example material).
    const REAL: &str = "$VNIMU,-00.0350,+00.4222,-00.6643,-00.015,+00.019,+09.948,+00.002066,-00.008442,-00.044656,+20.7,+084.322*66\r\n";

    #[test]
    fn parses_a_device_line() {
        let mut p = VnParser::new();
        let mut out = Vec::new();
        p.feed(REAL.as_bytes(), &mut out);
        assert_eq!(out.len(), 1);
        let m = out[0].clone().unwrap();
        assert_eq!(m.mag_gauss, [-0.035, 0.4222, -0.6643]);
        assert_eq!(m.accel, [-0.015, 0.019, 9.948]);
        assert!((m.gyro_deg_s[2] - (-0.044656f64).to_degrees()).abs() < 1e-12);
        assert_eq!((m.temp_c, m.pressure_kpa), (20.7, 84.322));
        assert_eq!(p.stats().parsed, 1);
    }

    #[test]
    fn crc16_is_xmodem() {
        assert_eq!(crc16(b"123456789"), 0x31C3);
        let body = &REAL.as_bytes()[1..REAL.find('*').unwrap()];
        let line = format!(
            "${}*{:04X}\r\n",
            core::str::from_utf8(body).unwrap(),
            crc16(body)
        );
        let mut out = Vec::new();
        VnParser::new().feed(line.as_bytes(), &mut out);
        assert!(out[0].is_ok());
    }

    #[test]
    fn each_error_kind() {
        let cases: &[(&str, VnError)] = &[
            (
                "$VNIMU,1,2*00\r\n",
                VnError::Checksum {
                    received: 0,
                    computed: checksum8(b"VNIMU,1,2") as u16,
                },
            ),
            ("$VNIMU,1,2\r\n", VnError::MissingChecksum),
            ("$VNIMU*1\n", VnError::ChecksumFormat),
            ("$VNIMU*ZZ\n", VnError::ChecksumFormat),
            ("$VNERR,03*72\r\n", VnError::Device("03".into())),
        ];
        for (line, want) in cases {
            let mut out = Vec::new();
            VnParser::new().feed(line.as_bytes(), &mut out);
            assert_eq!(out, vec![Err(want.clone())], "{line}");
        }
        let body = "VNIMU,1,2,3";
        let line = format!("${body}*{:02X}\n", checksum8(body.as_bytes()));
        assert_eq!(
            parse_line(&line.as_bytes()[1..line.len() - 1]),
            Err(VnError::FieldCount { got: 3 })
        );
        let body = "VNIMU,1,2,3,4,x,6,7,8,9,10,11";
        let line = format!("{body}*{:02X}", checksum8(body.as_bytes()));
        assert_eq!(
            parse_line(line.as_bytes()),
            Err(VnError::NonNumeric { index: 4 })
        );
        let body = "VNIMU,1,2,3,4,NaN,6,7,8,9,10,11";
        let line = format!("{body}*{:02X}", checksum8(body.as_bytes()));
        assert_eq!(
            parse_line(line.as_bytes()),
            Err(VnError::NonNumeric { index: 4 })
        );
    }

    #[test]
    fn unknown_types_ignored_and_counted() {
        let body = "VNYPR,-129.867,-000.355,-000.296";
        let line = format!("${body}*{:02X}\r\n{REAL}", checksum8(body.as_bytes()));
        let mut p = VnParser::new();
        let mut out = Vec::new();
        p.feed(line.as_bytes(), &mut out);
        assert_eq!(out.len(), 1);
        assert!(out[0].is_ok());
        assert_eq!(p.stats().ignored, 1);
    }

    #[test]
    fn too_long_then_resync() {
        let mut p = VnParser::new();
        let mut out = Vec::new();
        let long = format!("$VNIMU,{}", "1".repeat(MAX_LINE * 3));
        p.feed(long.as_bytes(), &mut out);
        p.feed(REAL.as_bytes(), &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0], Err(VnError::LineTooLong));
        assert!(out[1].is_ok());
        // A line cut by a new '$' is reported, the next one parsed.
        out.clear();
        p.feed(b"$VNIMU,1,2", &mut out);
        p.feed(REAL.as_bytes(), &mut out);
        assert_eq!(out[0], Err(VnError::Truncated));
        assert!(out[1].is_ok());
    }

    #[test]
    fn format_round_trips() {
        let m = VnImu {
            mag_gauss: [0.1, -0.2, 0.3],
            accel: [0.123, -9.806, 1.5],
            gyro_deg_s: [1.0, -2.0, 30.0],
            temp_c: 31.2,
            pressure_kpa: 101.325,
        };
        let line = format_vnimu(&m);
        let mut out = Vec::new();
        VnParser::new().feed(line.as_bytes(), &mut out);
        let got = out[0].clone().unwrap();
        assert_eq!(got.accel, m.accel);
        for i in 0..3 {
            assert!((got.gyro_deg_s[i] - m.gyro_deg_s[i]).abs() < 1e-4);
        }
        assert_eq!(got.temp_c, 31.2);
    }
}
