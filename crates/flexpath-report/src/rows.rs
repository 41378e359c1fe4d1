//! A run's log rows with their Cartesian errors, in order: held in memory ([`InMemory`]) or
//! spilled to a temporary file as the run goes ([`Spill`], read back as [`SpilledRows`]), so
//! that the analysis, `sim.csv`, the figures and the 3D view of a long run do not hold its
//! log (about 500 bytes per 1 ms cycle with its errors: 300 MB for ten minutes).
//!
//! Everything that reads a run's rows ([`crate::run::summarize_rows`],
//! [`crate::run::write_csv_rows`], [`crate::run::draw_run_rows`],
//! [`crate::view::run_moments_rows`]) goes through [`RunRows`]: one pass in order
//! ([`RunRows::visit`]) or a few rows by index ([`RunRows::pick`]).

use std::convert::Infallible;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};

use flexpath_rt::sim::CycleLog;
use nalgebra::Vector3;

use crate::run::CycleError;

/// The rows of a run, in order.
pub trait RunRows {
    /// What can go wrong reading them.
    type Error;

    /// How many rows.
    fn len(&self) -> usize;

    /// No rows at all.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Calls `f` with every row, in order.
    ///
    /// # Errors
    /// The rows could not be read.
    fn visit(&self, f: &mut dyn FnMut(&CycleLog, &CycleError)) -> Result<(), Self::Error>;

    /// The rows at `indices` (increasing, each below [`RunRows::len`]), in order.
    ///
    /// # Errors
    /// The rows could not be read.
    fn pick(&self, indices: &[usize]) -> Result<Vec<(CycleLog, CycleError)>, Self::Error>;
}

/// A run's log and its errors in memory (as [`flexpath_rt::sim::RunResult::log`] and
/// [`crate::run::analyse`] hold them); rows beyond the shorter of the two are left out. A log
/// without errors ([`InMemory::log`]) gives zero errors.
#[derive(Debug, Clone, Copy)]
pub struct InMemory<'a> {
    log: &'a [CycleLog],
    errors: Option<&'a [CycleError]>,
}

impl<'a> InMemory<'a> {
    /// The rows of `log` with `errors`.
    pub fn new(log: &'a [CycleLog], errors: &'a [CycleError]) -> Self {
        let n = log.len().min(errors.len());
        Self {
            log: &log[..n],
            errors: Some(&errors[..n]),
        }
    }

    /// The rows of `log`, for what reads no Cartesian error (the force's statistics and
    /// figure).
    pub fn log(log: &'a [CycleLog]) -> Self {
        Self { log, errors: None }
    }

    fn error(&self, i: usize) -> CycleError {
        self.errors
            .and_then(|e| e.get(i).copied())
            .unwrap_or_default()
    }
}

impl RunRows for InMemory<'_> {
    type Error = Infallible;

    fn len(&self) -> usize {
        self.log.len()
    }

    fn visit(&self, f: &mut dyn FnMut(&CycleLog, &CycleError)) -> Result<(), Infallible> {
        for (i, c) in self.log.iter().enumerate() {
            f(c, &self.error(i));
        }
        Ok(())
    }

    fn pick(&self, indices: &[usize]) -> Result<Vec<(CycleLog, CycleError)>, Infallible> {
        Ok(indices
            .iter()
            .filter_map(|&i| Some((*self.log.get(i)?, self.error(i))))
            .collect())
    }
}

/// The `f64`s of a row: the cycle's 50 and the errors' 10.
const FLOATS: usize = 60;
/// Bytes of a row in a spill file: the floats, three 32-bit integers and a byte of flags.
pub const ROW_BYTES: usize = FLOATS * 8 + 3 * 4 + 1;

/// Rows of a run written to an anonymous temporary file (in `$TMPDIR`) as it goes, every value
/// bit for bit; [`Spill::finish`] turns it into [`SpilledRows`] to read back.
#[derive(Debug)]
pub struct Spill {
    file: BufWriter<std::fs::File>,
    rows: usize,
}

impl Spill {
    /// An empty spill in a new temporary file.
    ///
    /// # Errors
    /// The temporary file could not be made.
    pub fn new() -> std::io::Result<Self> {
        Ok(Self::over(tempfile::tempfile()?))
    }

    /// An empty spill in a new anonymous temporary file in `dir` (a run's own directory: on
    /// the same file system as what the run writes, and gone with the process whatever
    /// happens).
    ///
    /// # Errors
    /// The temporary file could not be made there.
    pub fn new_in(dir: &std::path::Path) -> std::io::Result<Self> {
        Ok(Self::over(tempfile::tempfile_in(dir)?))
    }

    fn over(file: std::fs::File) -> Self {
        Self {
            file: BufWriter::with_capacity(1 << 20, file),
            rows: 0,
        }
    }

    /// Appends a row.
    ///
    /// # Errors
    /// The temporary file could not be written (a full disk).
    pub fn push(&mut self, c: &CycleLog, e: &CycleError) -> std::io::Result<()> {
        let mut buf = [0u8; ROW_BYTES];
        encode(c, e, &mut buf);
        self.file.write_all(&buf)?;
        self.rows += 1;
        Ok(())
    }

    /// Rows written so far.
    pub fn len(&self) -> usize {
        self.rows
    }

    /// No rows written yet.
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// The rows written, to read back.
    ///
    /// # Errors
    /// The last rows could not be written.
    pub fn finish(self) -> std::io::Result<SpilledRows> {
        let file = self.file.into_inner().map_err(|e| e.into_error())?;
        Ok(SpilledRows {
            file: std::sync::Mutex::new(file),
            rows: self.rows,
        })
    }
}

/// The rows of a [`Spill`], read back from its temporary file (which goes when this does).
/// Reads from several threads take turns (each read seeks the one file), so a callback of
/// [`RunRows::visit`] must not read the same rows again.
#[derive(Debug)]
pub struct SpilledRows {
    file: std::sync::Mutex<std::fs::File>,
    rows: usize,
}

impl SpilledRows {
    fn file(&self) -> std::sync::MutexGuard<'_, std::fs::File> {
        // A reader that panicked left no state behind but the file's offset, which every
        // read sets first.
        self.file
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn read_all(&self, f: &mut dyn FnMut(&CycleLog, &CycleError)) -> std::io::Result<()> {
        let guard = self.file();
        let mut file: &std::fs::File = &guard;
        file.seek(SeekFrom::Start(0))?;
        let mut reader = BufReader::with_capacity(1 << 20, file);
        let mut buf = [0u8; ROW_BYTES];
        for _ in 0..self.rows {
            reader.read_exact(&mut buf)?;
            let (c, e) = decode(&buf);
            f(&c, &e);
        }
        Ok(())
    }

    fn read_some(&self, indices: &[usize]) -> std::io::Result<Vec<(CycleLog, CycleError)>> {
        let guard = self.file();
        let mut file: &std::fs::File = &guard;
        let mut buf = [0u8; ROW_BYTES];
        let mut out = Vec::with_capacity(indices.len());
        for &i in indices.iter().filter(|&&i| i < self.rows) {
            file.seek(SeekFrom::Start((i * ROW_BYTES) as u64))?;
            file.read_exact(&mut buf)?;
            out.push(decode(&buf));
        }
        Ok(out)
    }
}

impl RunRows for SpilledRows {
    type Error = crate::Error;

    fn len(&self) -> usize {
        self.rows
    }

    fn visit(&self, f: &mut dyn FnMut(&CycleLog, &CycleError)) -> crate::Result<()> {
        self.read_all(f).map_err(crate::Error::Spill)
    }

    fn pick(&self, indices: &[usize]) -> crate::Result<Vec<(CycleLog, CycleError)>> {
        self.read_some(indices).map_err(crate::Error::Spill)
    }
}

fn floats(c: &CycleLog, e: &CycleError) -> [f64; FLOATS] {
    let mut v = [0.0; FLOATS];
    let mut k = 0;
    let mut put = |x: f64| {
        v[k] = x;
        k += 1;
    };
    put(c.t_s);
    for a in [&c.q, &c.q_measured, &c.qd, &c.qdd, &c.qddd, &c.q_ref] {
        a.iter().for_each(|&x| put(x));
    }
    for x in [
        c.s_s,
        c.rate,
        c.offset_m,
        c.force_n,
        c.force_target_n,
        c.force_true_n,
        c.surface_m,
    ] {
        put(x);
    }
    for x in e.expected_m.iter().chain(e.actual_m.iter()) {
        put(*x);
    }
    for x in [e.error_m, e.interpolation_m, e.compensation_m, e.path_m] {
        put(x);
    }
    v
}

fn encode(c: &CycleLog, e: &CycleError, out: &mut [u8; ROW_BYTES]) {
    for (chunk, x) in out.chunks_exact_mut(8).zip(floats(c, e)) {
        chunk.copy_from_slice(&x.to_le_bytes());
    }
    let ints = FLOATS * 8;
    out[ints..ints + 4].copy_from_slice(&c.point.to_le_bytes());
    out[ints + 4..ints + 8].copy_from_slice(&c.offset_index.to_le_bytes());
    out[ints + 8..ints + 12].copy_from_slice(&c.compute_ns.to_le_bytes());
    out[ints + 12] = u8::from(c.clamped)
        | u8::from(c.held) << 1
        | u8::from(c.violation) << 2
        | u8::from(c.contact) << 3;
}

fn decode(b: &[u8; ROW_BYTES]) -> (CycleLog, CycleError) {
    let mut k = 0usize;
    let mut next = || {
        let x = f64::from_le_bytes(b[k * 8..k * 8 + 8].try_into().unwrap_or([0; 8]));
        k += 1;
        x
    };
    let t_s = next();
    let mut joints = || -> [f64; 7] { std::array::from_fn(|_| next()) };
    let (q, q_measured, qd, qdd, qddd, q_ref) =
        (joints(), joints(), joints(), joints(), joints(), joints());
    let [s_s, rate, offset_m, force_n, force_target_n, force_true_n, surface_m] =
        std::array::from_fn(|_| next());
    let expected_m = Vector3::new(next(), next(), next());
    let actual_m = Vector3::new(next(), next(), next());
    let [error_m, interpolation_m, compensation_m, path_m] = std::array::from_fn(|_| next());
    let ints = FLOATS * 8;
    let word = |at: usize| -> [u8; 4] { b[at..at + 4].try_into().unwrap_or([0; 4]) };
    let flags = b[ints + 12];
    (
        CycleLog {
            t_s,
            q,
            q_measured,
            qd,
            qdd,
            qddd,
            q_ref,
            s_s,
            rate,
            point: u32::from_le_bytes(word(ints)),
            offset_index: i32::from_le_bytes(word(ints + 4)),
            offset_m,
            clamped: flags & 1 != 0,
            held: flags & 2 != 0,
            violation: flags & 4 != 0,
            compute_ns: u32::from_le_bytes(word(ints + 8)),
            force_n,
            force_target_n,
            contact: flags & 8 != 0,
            force_true_n,
            surface_m,
        },
        CycleError {
            expected_m,
            actual_m,
            error_m,
            interpolation_m,
            compensation_m,
            path_m,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(k: u32) -> (CycleLog, CycleError) {
        let f = |j: usize| f64::from(k) * 0.37 + j as f64 * 1e-3;
        (
            CycleLog {
                t_s: f(0),
                q: std::array::from_fn(f),
                q_measured: std::array::from_fn(|j| f(j + 10)),
                qd: std::array::from_fn(|j| -f(j + 20)),
                qdd: std::array::from_fn(|j| f(j + 30) * 1e5),
                qddd: std::array::from_fn(|j| f(j + 40) * 1e-9),
                q_ref: std::array::from_fn(|j| f(j + 50)),
                s_s: f(60),
                rate: 1.0 - 1e-16,
                point: k,
                offset_index: -(k as i32),
                offset_m: -f(61),
                clamped: k % 2 == 0,
                held: k % 3 == 0,
                violation: k % 5 == 0,
                compute_ns: k * 1001,
                force_n: f64::NAN,
                force_target_n: f64::INFINITY,
                contact: k % 7 == 0,
                force_true_n: -0.0,
                surface_m: f(62),
            },
            CycleError {
                expected_m: Vector3::new(f(63), f(64), f(65)),
                actual_m: Vector3::new(f(66), f(67), f(68)),
                error_m: f(69),
                interpolation_m: f(70),
                compensation_m: f(71),
                path_m: f(72),
            },
        )
    }

    fn bits(c: &CycleLog, e: &CycleError) -> Vec<u64> {
        floats(c, e).iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn spilled_rows_read_back_bit_for_bit_in_order_and_by_index() {
        let rows: Vec<_> = (0..2500).map(row).collect();
        let mut spill = Spill::new().unwrap();
        for (c, e) in &rows {
            spill.push(c, e).unwrap();
        }
        assert_eq!(spill.len(), 2500);
        let back = spill.finish().unwrap();
        let mut n = 0;
        back.visit(&mut |c, e| {
            let (c0, e0) = &rows[n];
            assert_eq!(bits(c, e), bits(c0, e0), "row {n}");
            assert_eq!(
                (c.point, c.offset_index, c.compute_ns),
                (c0.point, c0.offset_index, c0.compute_ns)
            );
            assert_eq!(
                (c.clamped, c.held, c.violation, c.contact),
                (c0.clamped, c0.held, c0.violation, c0.contact)
            );
            n += 1;
        })
        .unwrap();
        assert_eq!(n, 2500);
        // A second pass reads from the start again; picks read by index.
        let mut again = 0;
        back.visit(&mut |_, _| again += 1).unwrap();
        assert_eq!(again, 2500);
        let picked = back.pick(&[0, 7, 2499, 2500]).unwrap();
        assert_eq!(picked.len(), 3, "an index past the end is left out");
        for ((c, e), i) in picked.iter().zip([0usize, 7, 2499]) {
            assert_eq!(bits(c, e), bits(&rows[i].0, &rows[i].1));
        }
    }

    #[test]
    fn in_memory_rows_are_the_log_and_its_errors() {
        let rows: Vec<_> = (0..10).map(row).collect();
        let log: Vec<CycleLog> = rows.iter().map(|r| r.0).collect();
        let errors: Vec<CycleError> = rows.iter().map(|r| r.1).take(8).collect();
        let mem = InMemory::new(&log, &errors);
        assert_eq!(mem.len(), 8);
        let Ok(picked) = mem.pick(&[1, 9]);
        assert_eq!(picked.len(), 1);
        assert_eq!(picked[0].0.t_s.to_bits(), log[1].t_s.to_bits());
    }
}
