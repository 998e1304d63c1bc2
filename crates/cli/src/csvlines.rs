//! CSV reading shared by every CSV reader of the CLI (`solve`'s stations, the raw time
//! series): line numbers as an editor counts them (the `csv` crate's own count skips
//! comment lines after the header and runs one short per line with CRLF endings, as Excel
//! writes them, so lines are numbered here from the newlines actually read), the error for
//! a refused record and the numeric cell, each naming its line.

use std::cell::RefCell;
use std::rc::Rc;

/// The file's line numbers, counted here: the csv reader's own count skips comment lines
/// after the header and runs one short per line with CRLF endings (as Excel writes), so
/// the line an error named was not the editor's. [`LineCounter`] notes the byte offset of
/// every `\n` it hands to the csv reader; [`Lines::line_ending_at`] turns the offset where
/// a record ends into its 1-based line. Only newlines within the csv reader's read-ahead
/// are held.
#[derive(Default)]
pub(crate) struct Lines {
    /// Offsets of newlines not yet passed by a record.
    pending: std::collections::VecDeque<u64>,
    /// Newlines before `pending`'s first.
    passed: u64,
    /// Bytes read so far.
    read: u64,
}

impl Lines {
    /// 1-based line of a record that ends just before offset `end` (the csv reader's
    /// position after reading it; not before an earlier call's): the line of its last byte,
    /// which is its terminator. The record's *start* the csv reader reports is no help: it
    /// is where parsing began, before any comment lines it skipped, and after a CRLF it is
    /// the LF.
    pub(crate) fn line_ending_at(&mut self, end: u64) -> u64 {
        while self.pending.front().is_some_and(|&nl| nl + 1 < end) {
            self.pending.pop_front();
            self.passed += 1;
        }
        self.passed + 1
    }
}

/// `inner`, with the newlines it passes noted in a shared [`Lines`].
pub(crate) struct LineCounter<R> {
    inner: R,
    lines: Rc<RefCell<Lines>>,
}

impl<R: std::io::Read> std::io::Read for LineCounter<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(out)?;
        let mut l = self.lines.borrow_mut();
        let base = l.read;
        for (i, b) in out[..n].iter().enumerate() {
            if *b == b'\n' {
                l.pending.push_back(base + i as u64);
            }
        }
        l.read = base + n as u64;
        Ok(n)
    }
}

/// Wrap `input` for a csv reader; ask the returned [`Lines`] for the line of the record the
/// reader just read (`line_ending_at(reader.position().byte())`).
pub(crate) fn counted<R: std::io::Read>(input: R) -> (LineCounter<R>, Rc<RefCell<Lines>>) {
    let lines = Rc::new(RefCell::new(Lines::default()));
    (
        LineCounter {
            inner: input,
            lines: lines.clone(),
        },
        lines,
    )
}

/// The error for a record the csv reader refused, on file line `line`.
pub(crate) fn record_error(e: &csv::Error, line: u64) -> anyhow::Error {
    match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => anyhow::anyhow!("line {line}: {len} fields, expected {expected_len}"),
        csv::ErrorKind::Utf8 { .. } => anyhow::anyhow!("line {line}: not valid UTF-8"),
        _ => anyhow::anyhow!("line {line}: {e}"),
    }
}

/// A numeric cell: `None` when empty, an error naming the line and column when it is not
/// a finite number.
pub(crate) fn number_cell(
    rec: &csv::StringRecord,
    idx: usize,
    name: &str,
    line: u64,
) -> anyhow::Result<Option<f64>> {
    let cell = rec.get(idx).unwrap_or("").trim();
    if cell.is_empty() {
        return Ok(None);
    }
    match cell.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(Some(v)),
        Ok(_) => anyhow::bail!("line {line}, column '{name}': non-finite value '{cell}'"),
        Err(_) => anyhow::bail!("line {line}, column '{name}': '{cell}' is not a number"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_records_line_is_the_line_of_its_terminator() {
        use std::io::Read;
        let lines = Rc::new(RefCell::new(Lines::default()));
        let mut r = LineCounter {
            inner: &b"a\r\nb\n\nc"[..],
            lines: lines.clone(),
        };
        let mut buf = [0u8; 3];
        while r.read(&mut buf).unwrap() > 0 {}
        let mut l = lines.borrow_mut();
        // "a\r\n" ends at 3, "b\n" at 5, "\n" at 6, "c" at 7.
        assert_eq!(l.line_ending_at(3), 1);
        assert_eq!(l.line_ending_at(5), 2);
        assert_eq!(l.line_ending_at(6), 3);
        assert_eq!(l.line_ending_at(7), 4);
        assert_eq!(l.line_ending_at(7), 4);
        assert!(l.pending.is_empty());
    }
}
