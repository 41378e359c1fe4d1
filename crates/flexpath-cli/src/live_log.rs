//! The log of `flexpath run` kept on disk as the run goes (`run.live.csv`): the 1 kHz loop
//! hands every cycle's row to a [`LogTap`] without waiting, a writer thread gathers the rows
//! and writes them, whole, every 50 ms. A process that is killed (SIGKILL) leaves the rows up
//! to its last write, ending at a whole row; a run that ends writes the full `run.csv` and
//! removes this file.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use flexpath_rt::control::{CycleLog, LogTap};

/// The file's name in the run directory.
pub(crate) const LIVE_CSV: &str = "run.live.csv";

/// Rows the ring holds (4 s at 1 kHz) before the loop has to drop one.
const RING_ROWS: usize = 4096;

/// How often the writer flushes to the file.
const FLUSH_EVERY: Duration = Duration::from_millis(50);

/// The writer thread and where it writes.
#[derive(Debug)]
pub(crate) struct LiveLog {
    thread: std::thread::JoinHandle<Result<u64>>,
    done: Arc<AtomicBool>,
    path: PathBuf,
}

fn header() -> String {
    let mut h = String::from("t");
    for p in ["q", "qmeas"] {
        for j in 1..=7 {
            h.push_str(&format!(",{p}{j}"));
        }
    }
    h + ",s,rate,point,offset_m,clamped,held,violation,force_n\n"
}

fn row(out: &mut impl Write, c: &CycleLog) -> std::io::Result<()> {
    write!(out, "{:.3}", c.t_s)?;
    for v in c.q.iter().chain(&c.q_measured) {
        write!(out, ",{v}")?;
    }
    writeln!(
        out,
        ",{},{},{},{},{},{},{},{}",
        c.s_s,
        c.rate,
        c.point,
        c.offset_m,
        u8::from(c.clamped),
        u8::from(c.held),
        u8::from(c.violation),
        c.force_n
    )
}

impl LiveLog {
    /// Creates `dir/run.live.csv` with its header and starts the writer; returns the tap for
    /// [`flexpath_rt::control::RunOptions::tap`].
    pub(crate) fn start(dir: &Path) -> Result<(LogTap, Self)> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join(LIVE_CSV);
        let mut file = std::fs::File::create(&path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        file.write_all(header().as_bytes())?;
        // Rows gather here and go to the file whole (never a row cut by a full buffer), at
        // least every FLUSH_EVERY.
        let mut out: Vec<u8> = Vec::with_capacity(1 << 17);
        let (tap, mut rows) = LogTap::new(RING_ROWS);
        let done = Arc::new(AtomicBool::new(false));
        let stop = Arc::clone(&done);
        let thread = std::thread::Builder::new()
            .name("flexpath-live-log".into())
            .spawn(move || -> Result<u64> {
                let mut written = 0u64;
                let mut flushed = Instant::now();
                loop {
                    // The flag first: rows pushed before it was raised are all read below.
                    let finishing = stop.load(Ordering::Acquire);
                    while let Ok(c) = rows.pop() {
                        row(&mut out, &c)?;
                        written += 1;
                    }
                    if finishing || flushed.elapsed() >= FLUSH_EVERY || out.len() > 1 << 16 {
                        file.write_all(&out)?;
                        out.clear();
                        flushed = Instant::now();
                    }
                    if finishing {
                        return Ok(written);
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            })
            .context("cannot start the log writer")?;
        Ok((tap, Self { thread, done, path }))
    }

    /// Stops the writer once it has written every row handed to it; returns the rows written.
    pub(crate) fn finish(self) -> Result<u64> {
        self.done.store(true, Ordering::Release);
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the log writer panicked"))?
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// The file, for removal once the full log is written.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }
}
