//! CSV reading shared by every CSV reader of the CLI (`solve`'s stations, the raw time
//! series): line numbers as an editor counts them (the `csv` crate's own count skips
//! comment lines after the header and runs one short per line with CRLF endings, as Excel
//! writes them, so lines are numbered here from the newlines actually read), the one way a
//! table is opened (header row, `#` comments, trimmed cells, fixed width, columns by name:
//! [`Table`]), the error for a refused record and the numeric cell, each naming its line.

use std::cell::RefCell;
use std::collections::HashMap;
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

/// A CSV table as every reader of the CLI takes it: a header row, `#` comment lines, cells
/// trimmed, every row as wide as the header, lines counted as an editor counts them.
pub(crate) struct Table<R: std::io::Read> {
    rdr: csv::Reader<LineCounter<R>>,
    lines: Rc<RefCell<Lines>>,
    rec: csv::StringRecord,
}

/// The header of a [`Table`]: the index of each known column, and a note for every column
/// ignored.
pub(crate) struct Header {
    pub columns: HashMap<String, usize>,
    pub notes: Vec<String>,
}

impl Header {
    /// Index of column `name`, if the header has it.
    pub(crate) fn get(&self, name: &str) -> Option<usize> {
        self.columns.get(name).copied()
    }

    /// Index of each of `names`; an error naming the first one missing (`need` says what
    /// the file must have).
    pub(crate) fn require<const N: usize>(
        &self,
        names: [&str; N],
        need: &str,
    ) -> anyhow::Result<[usize; N]> {
        let mut out = [0; N];
        for (o, name) in out.iter_mut().zip(names) {
            *o = self.get(name).ok_or_else(|| {
                anyhow::anyhow!("header: missing required column '{name}' ({need})")
            })?;
        }
        Ok(out)
    }
}

/// Open `input` as a [`Table`]: read its header, keep the columns `known` accepts (each at
/// most once) and note the others as ignored. An empty file is an error saying what was
/// `expected`.
pub(crate) fn table<R: std::io::Read>(
    input: R,
    known: impl Fn(&str) -> bool,
    expected: &str,
) -> anyhow::Result<(Table<R>, Header)> {
    let (input, lines) = counted(input);
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .flexible(false)
        .from_reader(input);
    let headers = rdr
        .headers()
        .map_err(|e| anyhow::anyhow!("bad header: {e}"))?
        .clone();
    if headers.is_empty() || headers.iter().all(|h| h.is_empty()) {
        anyhow::bail!("empty file: no header line (expected {expected})");
    }
    let mut header = Header {
        columns: HashMap::new(),
        notes: Vec::new(),
    };
    for (i, h) in headers.iter().enumerate() {
        if known(h) {
            if header.columns.insert(h.to_string(), i).is_some() {
                anyhow::bail!("header: column '{h}' appears twice");
            }
        } else {
            header.notes.push(format!("ignored column '{h}'"));
        }
    }
    let table = Table {
        rdr,
        lines,
        rec: csv::StringRecord::new(),
    };
    Ok((table, header))
}

impl<R: std::io::Read> Table<R> {
    /// The next row and its file line; `None` at the end; an error naming the line of a row
    /// the csv reader refused. One record buffer is reused for every row.
    pub(crate) fn next_row(&mut self) -> anyhow::Result<Option<(&csv::StringRecord, u64)>> {
        let more = self.rdr.read_record(&mut self.rec);
        let line = self
            .lines
            .borrow_mut()
            .line_ending_at(self.rdr.position().byte());
        match more {
            Ok(true) => Ok(Some((&self.rec, line))),
            Ok(false) => Ok(None),
            Err(e) => Err(record_error(&e, line)),
        }
    }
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

/// A numeric cell that must be there: [`number_cell`], with an empty cell an error too.
pub(crate) fn required_number(
    rec: &csv::StringRecord,
    idx: usize,
    name: &str,
    line: u64,
) -> anyhow::Result<f64> {
    number_cell(rec, idx, name, line)?
        .ok_or_else(|| anyhow::anyhow!("line {line}, column '{name}': empty cell"))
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
