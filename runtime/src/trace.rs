//! Traces as column tables, read from and written to CSV.
//!
//! The CSV dialect is the plainest one: a header row of column names, comma-separated finite
//! numbers, no quoting; blank lines and lines starting with `#` are skipped. Numbers are written
//! with Rust's shortest round-trip formatting, so a written trace reads back bit for bit and its
//! SHA-256 identifies the run.

use std::path::Path;

use sha2::{Digest, Sha256};

/// A CSV that cannot be used; the message names the file, line and column.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct TableError(pub String);

/// Named numeric columns of equal length.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Table {
    /// Where the table came from (for messages).
    pub source: String,
    /// Column names.
    pub names: Vec<String>,
    /// Column data, one vector per name.
    pub cols: Vec<Vec<f64>>,
}

impl Table {
    /// An empty table with these columns, each with room for `capacity` rows.
    pub fn with_columns(names: &[String], capacity: usize) -> Table {
        Table {
            source: String::new(),
            names: names.to_vec(),
            cols: names.iter().map(|_| Vec::with_capacity(capacity)).collect(),
        }
    }

    /// Reads a CSV file.
    pub fn read_path(path: &Path) -> Result<Table, TableError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| TableError(format!("cannot read {}: {e}", path.display())))?;
        Table::parse(&text, &path.display().to_string())
    }

    /// Parses CSV text (the `csv` crate: a header row, `#` comment lines and blank lines
    /// skipped, cells trimmed); `source` names it in messages, with the line and the column.
    pub fn parse(text: &str, source: &str) -> Result<Table, TableError> {
        let mut rdr = csv::ReaderBuilder::new()
            .comment(Some(b'#'))
            .trim(csv::Trim::All)
            .flexible(true)
            .from_reader(text.as_bytes());
        let header_err = |e: csv::Error| TableError(format!("{source}: header: {e}"));
        let names: Vec<String> = rdr
            .headers()
            .map_err(header_err)?
            .iter()
            .map(str::to_string)
            .collect();
        if names.is_empty() || (names.len() == 1 && names[0].is_empty()) {
            return Err(TableError(format!("{source}: empty file (no header row)")));
        }
        let header_line = text
            .lines()
            .position(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
            .map_or(1, |i| i + 1);
        for (i, n) in names.iter().enumerate() {
            if n.is_empty() {
                return Err(TableError(format!(
                    "{source}: line {header_line}: column {} has no name",
                    i + 1
                )));
            }
            if names[..i].contains(n) {
                return Err(TableError(format!(
                    "{source}: line {header_line}: duplicate column `{n}`"
                )));
            }
        }
        let mut cols: Vec<Vec<f64>> = names.iter().map(|_| Vec::new()).collect();
        let mut rec = csv::StringRecord::new();
        let mut at = (0usize, 1usize);
        loop {
            match rdr.read_record(&mut rec) {
                Ok(false) => break,
                Ok(true) => {}
                Err(e) => return Err(TableError(format!("{source}: {e}"))),
            }
            let line = rec
                .position()
                .map_or(0, |p| line_of(text, p.byte() as usize, &mut at));
            if rec.len() != names.len() {
                return Err(TableError(format!(
                    "{source}: line {line}: {} fields, the header has {}",
                    rec.len(),
                    names.len()
                )));
            }
            for (j, cell) in rec.iter().enumerate() {
                let v: f64 = cell.parse().map_err(|_| {
                    TableError(format!(
                        "{source}: line {line}: column `{}`: not a number: `{cell}`",
                        names[j]
                    ))
                })?;
                if !v.is_finite() {
                    return Err(TableError(format!(
                        "{source}: line {line}: column `{}`: not finite: `{cell}`",
                        names[j]
                    )));
                }
                cols[j].push(v);
            }
        }
        Ok(Table {
            source: source.to_string(),
            names,
            cols,
        })
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.cols.first().map_or(0, Vec::len)
    }

    /// A column by name.
    pub fn column(&self, name: &str) -> Result<&[f64], TableError> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| self.cols[i].as_slice())
            .ok_or_else(|| {
                TableError(format!(
                    "{}: missing column `{name}` (columns: {})",
                    self.source,
                    self.names.join(", ")
                ))
            })
    }

    /// Whether the table has a column.
    pub fn has(&self, name: &str) -> bool {
        self.names.iter().any(|n| n == name)
    }

    /// Checks that column `name` strictly increases; the message names the first offending line
    /// (assuming no skipped lines between data rows).
    pub fn check_time_axis(&self, name: &str) -> Result<(), TableError> {
        let t = self.column(name)?;
        for (i, w) in t.windows(2).enumerate() {
            if w[1] <= w[0] {
                return Err(TableError(format!(
                    "{}: data row {}: `{name}` goes backwards or repeats ({} after {})",
                    self.source,
                    i + 2,
                    w[1],
                    w[0]
                )));
            }
        }
        Ok(())
    }

    /// The table as CSV text.
    pub fn to_csv(&self) -> String {
        let mut s = String::with_capacity(self.rows() * self.names.len() * 12 + 256);
        push_csv_header(&mut s, &self.names);
        let mut row = vec![0.0; self.names.len()];
        for r in 0..self.rows() {
            for (v, c) in row.iter_mut().zip(&self.cols) {
                *v = c[r];
            }
            push_csv_row(&mut s, &row);
        }
        s
    }
}

/// The 1-based line of the record that starts at or after `byte`: the csv crate counts neither
/// blank nor comment lines, and a record's offset is where the skipping began. `from` is the
/// last `(byte, line)` found (the records come in order), so a whole file costs one pass.
fn line_of(text: &str, byte: usize, from: &mut (usize, usize)) -> usize {
    let mut b = byte.min(text.len()).max(from.0);
    while let Some(rest) = text.get(b..) {
        let end = rest.find('\n').map_or(rest.len(), |i| i + 1);
        let l = rest[..end].trim();
        if !(l.is_empty() || l.starts_with('#')) || end == 0 {
            break;
        }
        b += end;
    }
    let line = from.1
        + text.as_bytes()[from.0..b]
            .iter()
            .filter(|&&c| c == b'\n')
            .count();
    *from = (b, line);
    line
}

/// Appends the CSV header line (the one format of every trace the bench writes).
pub fn push_csv_header(s: &mut String, names: &[String]) {
    s.push_str(&names.join(","));
    s.push('\n');
}

/// Appends one CSV row: shortest round-trip formatting of each value, so a trace read back is
/// bit-exact and two writers of the same rows produce the same bytes.
pub fn push_csv_row(s: &mut String, row: &[f64]) {
    use std::fmt::Write;
    for (j, v) in row.iter().enumerate() {
        if j > 0 {
            s.push(',');
        }
        write!(s, "{v}").expect("writing to a String");
    }
    s.push('\n');
}

/// Hex SHA-256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// Lower-case hex of a digest.
pub fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes
        .iter()
        .fold(String::with_capacity(2 * bytes.len()), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
}

/// Why a trace could not be written: the OS error, and how far the file got (whole rows only:
/// a failed write is cut back to the last whole row).
#[derive(Debug, thiserror::Error)]
#[error("writing {path}: {source}{}; the file holds the {rows} whole rows before it", if .source.raw_os_error() == Some(28) { " (disk full)" } else { "" })]
pub struct TraceWriteError {
    /// The file.
    pub path: String,
    /// Whole rows in it.
    pub rows: u64,
    /// The error.
    pub source: std::io::Error,
}

impl TraceWriteError {
    /// The disk (or the quota) is full.
    pub fn disk_full(&self) -> bool {
        matches!(self.source.raw_os_error(), Some(28) | Some(122))
    }
}

/// Appends whole records to a file: a write that fails (a full disk) is cut back to the last
/// whole record, so a reader never sees a partial one.
struct WholeRecords {
    file: std::fs::File,
    path: std::path::PathBuf,
    committed_bytes: u64,
    committed: u64,
}

impl WholeRecords {
    fn create(path: &Path) -> std::io::Result<WholeRecords> {
        Ok(WholeRecords {
            file: std::fs::File::create(path)?,
            path: path.to_path_buf(),
            committed_bytes: 0,
            committed: 0,
        })
    }

    /// Writes `bytes` holding `records` whole records. When the disk fills part way, the whole
    /// records of what went out are kept (`cut` gives the bytes and records of a written
    /// prefix's whole records) and the rest is cut off.
    fn append(
        &mut self,
        bytes: &[u8],
        records: u64,
        cut: impl Fn(&[u8]) -> (usize, u64),
    ) -> Result<(), TraceWriteError> {
        use std::io::{Seek, SeekFrom, Write};
        let mut done = 0;
        let failure = loop {
            if done == bytes.len() {
                break None;
            }
            match self.file.write(&bytes[done..]) {
                Ok(0) => break Some(std::io::Error::from(std::io::ErrorKind::WriteZero)),
                Ok(n) => done += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => break Some(e),
            }
        };
        match failure {
            None => {
                self.committed_bytes += bytes.len() as u64;
                self.committed += records;
                Ok(())
            }
            Some(source) => {
                let (keep, whole) = cut(&bytes[..done]);
                self.committed_bytes += keep as u64;
                self.committed += whole;
                // Cut the partial record off; shrinking needs no space.
                let _ = self.file.set_len(self.committed_bytes);
                let _ = self.file.seek(SeekFrom::Start(self.committed_bytes));
                Err(TraceWriteError {
                    path: self.path.display().to_string(),
                    rows: self.committed,
                    source,
                })
            }
        }
    }

    fn sync(&self) -> Result<(), TraceWriteError> {
        self.file.sync_all().map_err(|source| TraceWriteError {
            path: self.path.display().to_string(),
            rows: self.committed,
            source,
        })
    }
}

/// A trace file written as rows arrive: whole rows only (a failed write is cut back to the last
/// whole row), hashed exactly as written.
pub struct TraceWriter {
    out: WholeRecords,
    hash: Sha256,
    hashed: usize,
    buf: String,
    buf_rows: u64,
}

impl TraceWriter {
    /// Creates `path` and writes the header.
    pub fn create(path: &Path, columns: &[String]) -> std::io::Result<TraceWriter> {
        let mut w = TraceWriter {
            out: WholeRecords::create(path)?,
            hash: Sha256::new(),
            hashed: 0,
            buf: String::with_capacity(1 << 17),
            buf_rows: 0,
        };
        push_csv_header(&mut w.buf, columns);
        Ok(w)
    }

    /// Appends a row (buffered; whole rows reach the file).
    pub fn push(&mut self, row: &[f64]) -> Result<(), TraceWriteError> {
        push_csv_row(&mut self.buf, row);
        self.buf_rows += 1;
        if self.buf.len() > (1 << 16) {
            self.flush_rows()?;
        }
        Ok(())
    }

    /// Hands every whole row so far to the operating system (survives a crash of this process;
    /// `finish` syncs to disk).
    pub fn flush_to_os(&mut self) -> Result<(), TraceWriteError> {
        self.flush_rows()
    }

    /// Hands the buffered rows to the file.
    pub fn flush_rows(&mut self) -> Result<(), TraceWriteError> {
        if self.buf.is_empty() {
            return Ok(());
        }
        // The header (in the first buffer) is no row: `buf_rows` counts rows only.
        let header = u64::from(self.out.committed_bytes == 0);
        let r = self.out.append(self.buf.as_bytes(), self.buf_rows, |w| {
            let keep = w.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
            let lines = w[..keep].iter().filter(|&&b| b == b'\n').count() as u64;
            (keep, lines.saturating_sub(header))
        });
        match r {
            Ok(()) => self.hash.update(self.buf.as_bytes()),
            Err(e) => {
                let kept = self.out.committed_bytes as usize - self.hashed;
                self.hash
                    .update(&self.buf.as_bytes()[..kept.min(self.buf.len())]);
                self.buf.clear();
                return Err(e);
            }
        }
        self.hashed = self.out.committed_bytes as usize;
        self.buf.clear();
        self.buf_rows = 0;
        Ok(())
    }

    /// Whole rows in the file so far.
    pub fn rows_written(&self) -> u64 {
        self.out.committed
    }

    /// Flushes everything to disk and returns the SHA-256 of the bytes written.
    pub fn finish(mut self) -> Result<String, TraceWriteError> {
        self.flush_rows()?;
        self.out.sync()?;
        Ok(hex(&self.hash.finalize()))
    }

    /// The SHA-256 of what the file holds (after a failed write: its whole rows).
    pub fn hash_so_far(&self) -> String {
        hex(&self.hash.clone().finalize())
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.out.path
    }
}

/// The spill file's name in a run's directory.
pub const SPILL_FILE: &str = "trace.rows";

/// The raw rows of a lockstep run, spilled as they come (native-endian f64, `columns` per
/// row, read back on the same machine): a few hundred thousand rows per second cost a copy
/// into the page cache instead of formatting, the recorder's memory stays bounded whatever the
/// run's length, and the rows are on the OS's side within [`RowSpill::FLUSH_VALUES`] whatever
/// dies. [`spill_to_csv`] turns them into the trace (the recorder at the end, or `bench-server`
/// after a recorder's crash).
pub struct RowSpill {
    out: WholeRecords,
    // Values, not bytes: a row is one memcpy (this runs on the plant's core in lockstep).
    buf: Vec<f64>,
    buf_rows: u64,
    row_bytes: usize,
}

impl RowSpill {
    /// Values buffered before a write (1 MiB).
    pub const FLUSH_VALUES: usize = 1 << 17;

    /// Creates `path` for rows of `columns` values.
    pub fn create(path: &Path, columns: usize) -> std::io::Result<RowSpill> {
        Ok(RowSpill {
            out: WholeRecords::create(path)?,
            buf: Vec::with_capacity(Self::FLUSH_VALUES + columns),
            buf_rows: 0,
            row_bytes: 8 * columns,
        })
    }

    /// Appends a row (of the `columns` values given at creation).
    pub fn push(&mut self, row: &[f64]) -> Result<(), TraceWriteError> {
        debug_assert_eq!(8 * row.len(), self.row_bytes);
        self.buf.extend_from_slice(row);
        self.buf_rows += 1;
        if self.buf.len() >= Self::FLUSH_VALUES {
            self.flush()?;
        }
        Ok(())
    }

    /// Hands the buffered rows to the OS.
    pub fn flush(&mut self) -> Result<(), TraceWriteError> {
        if !self.buf.is_empty() {
            let row = self.row_bytes.max(1);
            let r = self
                .out
                .append(bytemuck::cast_slice(&self.buf), self.buf_rows, |w| {
                    let keep = w.len() / row * row;
                    (keep, (keep / row) as u64)
                });
            self.buf.clear();
            self.buf_rows = 0;
            r?;
        }
        Ok(())
    }

    /// Whole rows in the file.
    pub fn rows_written(&self) -> u64 {
        self.out.committed
    }
}

/// Formats the whole rows of a [`RowSpill`] file (written on this machine) into a CSV trace (the same bytes as rows
/// pushed to a [`TraceWriter`]); returns the rows and the SHA-256. A partial last row (a spill
/// cut by a crash) is left out.
pub fn spill_to_csv(
    spill: &Path,
    csv: &Path,
    columns: &[String],
) -> Result<(u64, String), TraceWriteError> {
    use std::io::Read;
    let n = columns.len().max(1);
    let open_err = |source| TraceWriteError {
        path: spill.display().to_string(),
        rows: 0,
        source,
    };
    let mut f = std::fs::File::open(spill).map_err(open_err)?;
    let mut w = TraceWriter::create(csv, columns).map_err(|source| TraceWriteError {
        path: csv.display().to_string(),
        rows: 0,
        source,
    })?;
    let row_bytes = 8 * n;
    let mut chunk = vec![0u8; row_bytes * 4096];
    let mut have = 0usize;
    let mut row = vec![0.0; n];
    loop {
        let got = f.read(&mut chunk[have..]).map_err(open_err)?;
        have += got;
        let whole = have / row_bytes * row_bytes;
        for r in chunk[..whole].chunks_exact(row_bytes) {
            for (x, b) in row.iter_mut().zip(r.chunks_exact(8)) {
                *x = f64::from_ne_bytes(b.try_into().expect("8 bytes"));
            }
            w.push(&row)?;
        }
        chunk.copy_within(whole..have, 0);
        have -= whole;
        if got == 0 {
            break;
        }
    }
    let rows = w.rows_written() + w.buf_rows;
    let sha = w.finish()?;
    Ok((rows, sha))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_bit_exact() {
        let mut t = Table::with_columns(&["t_s".into(), "x".into()], 3);
        t.cols[0].extend([0.0, 0.001, 0.002]);
        t.cols[1].extend([0.1 + 0.2, -1e-300, 12345.678901234567]);
        let back = Table::parse(&t.to_csv(), "mem").unwrap();
        for (a, b) in t.cols[1].iter().zip(&back.cols[1]) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    #[test]
    fn comments_and_blank_lines_are_skipped_and_lines_still_counted() {
        let t = Table::parse("# made by hand\nt_s, a\n\n0,1\n# note\n0.1, 2\n", "f.csv").unwrap();
        assert_eq!(t.names, ["t_s", "a"]);
        assert_eq!(t.column("a").unwrap(), [1.0, 2.0]);
        let e = Table::parse("# c\nt_s,a\n0,1\n\n0.1,x\n", "f.csv").unwrap_err();
        assert!(e.0.contains("line 5"), "{e}");
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = Table::parse("t_s,accel_mps2\n0,1\n0.1,NaN\n", "f.csv").unwrap_err();
        assert!(e.0.contains("line 3") && e.0.contains("accel_mps2"), "{e}");
        let e = Table::parse("t_s,accel_mps2\n0,abc\n", "f.csv").unwrap_err();
        assert!(e.0.contains("line 2") && e.0.contains("abc"), "{e}");
        let e = Table::parse("t_s,accel_mps2\n0,1,2\n", "f.csv").unwrap_err();
        assert!(e.0.contains("3 fields"), "{e}");
        let t = Table::parse("t_s\n0\n", "f.csv").unwrap();
        assert!(
            t.column("accel_mps2")
                .unwrap_err()
                .0
                .contains("missing column `accel_mps2`")
        );
        let t = Table::parse("t_s\n0\n0.2\n0.1\n", "f.csv").unwrap();
        assert!(
            t.check_time_axis("t_s")
                .unwrap_err()
                .0
                .contains("backwards")
        );
    }
}
