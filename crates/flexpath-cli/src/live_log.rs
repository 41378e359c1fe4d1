//! The log of `flexpath run`, kept on disk as the run goes, so that its memory does not grow
//! with the scan. The 1 kHz loop hands every cycle's row to a [`LogTap`] without waiting; a
//! drainer thread empties the tap's ring into a channel every 2 ms (it never waits on a disk,
//! so the ring's 4 s fill only if it is not scheduled for that long); a writer thread takes
//! the rows from the channel and
//! - writes them to `run.live.csv`, whole rows every 50 ms: a process that is killed
//!   (SIGKILL) leaves the rows up to its last write, ending at a whole row;
//! - writes them, with their Cartesian errors, to an anonymous temporary file in the run's
//!   directory ([`Spill`]), from which `run.csv`, `summary.json`, the figures and the 3D view
//!   are made once the arm is at rest ([`Recorded::rows`]); then `run.live.csv` goes.
//!
//! Should the disk stall, the rows wait in the channel (memory grows only then); should it
//! fail, the rows from then on are counted and dropped, and [`LiveLog::finish`] says so.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use flexpath_core::plan::PlanHead;
use flexpath_core::RobotModel;
use flexpath_report::rows::{Spill, SpilledRows};
use flexpath_rt::control::{CycleLog, LogTap};

/// The file's name in the run directory.
pub(crate) const LIVE_CSV: &str = "run.live.csv";

/// Rows the ring holds (4 s at 1 kHz) before the loop has to drop one.
pub(crate) const RING_ROWS: usize = 4096;

/// How often the writer flushes to the file.
const FLUSH_EVERY: Duration = Duration::from_millis(50);

/// How often the drainer empties the ring.
const DRAIN_EVERY: Duration = Duration::from_millis(2);

/// The drainer and writer threads and where they write.
#[derive(Debug)]
pub(crate) struct LiveLog {
    drainer: std::thread::JoinHandle<()>,
    writer: std::thread::JoinHandle<Result<Recorded>>,
    done: Arc<AtomicBool>,
    path: PathBuf,
}

/// What the writer kept of a run: every row handed to it, with its Cartesian errors (the
/// same rows as in `run.live.csv`).
#[derive(Debug)]
pub(crate) struct Recorded {
    pub rows: SpilledRows,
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
    /// Creates `dir/run.live.csv` with its header and the temporary file beside it, and starts
    /// the threads; returns the tap for [`flexpath_rt::control::RunOptions::tap`]. The writer
    /// computes each row's Cartesian errors on `plan`'s path with `model`.
    pub(crate) fn start(dir: &Path, model: RobotModel, plan: PlanHead) -> Result<(LogTap, Self)> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join(LIVE_CSV);
        let mut file = std::fs::File::create(&path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        file.write_all(header().as_bytes())?;
        let mut spill = Spill::new_in(dir).with_context(|| {
            format!(
                "cannot make a temporary file for the run's log in {}",
                dir.display()
            )
        })?;
        let (tap, mut ring) = LogTap::new(RING_ROWS);
        let (tx, rx) = std::sync::mpsc::channel::<CycleLog>();
        let done = Arc::new(AtomicBool::new(false));
        let stop = Arc::clone(&done);
        let drainer = std::thread::Builder::new()
            .name("flexpath-log-drain".into())
            .spawn(move || loop {
                // The flag first: rows pushed before it was raised are all taken below.
                let finishing = stop.load(Ordering::Acquire);
                while let Ok(c) = ring.pop() {
                    // The writer outlives the drainer unless it panicked.
                    let _ = tx.send(c);
                }
                if finishing {
                    // Dropping the sender tells the writer that every row is in.
                    return;
                }
                std::thread::sleep(DRAIN_EVERY);
            })
            .context("cannot start the log's drainer")?;
        let live_path = path.clone();
        let shown = dir.display().to_string();
        let writer = std::thread::Builder::new()
            .name("flexpath-log-write".into())
            .spawn(move || -> Result<Recorded> {
                // Rows gather here and go to run.live.csv whole (never a row cut by a full
                // buffer), at least every FLUSH_EVERY.
                let mut out: Vec<u8> = Vec::with_capacity(1 << 17);
                let mut kept = 0u64;
                let mut lost = 0u64;
                let mut failed: Option<anyhow::Error> = None;
                let mut flushed = Instant::now();
                let mut record = |c: &CycleLog, out: &mut Vec<u8>| -> Result<()> {
                    let e = flexpath_report::run::cycle_error(&plan, &model, c);
                    spill.push(c, &e).with_context(|| {
                        format!("writing the run's log to its temporary file in {shown}")
                    })?;
                    row(out, c).context("formatting run.live.csv")
                };
                loop {
                    let finished = match rx.recv_timeout(FLUSH_EVERY) {
                        Ok(c) => {
                            if failed.is_none() {
                                match record(&c, &mut out) {
                                    Ok(()) => kept += 1,
                                    Err(e) => failed = Some(e),
                                }
                            } else {
                                lost += 1;
                            }
                            false
                        }
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => false,
                        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => true,
                    };
                    if failed.is_none()
                        && (finished || flushed.elapsed() >= FLUSH_EVERY || out.len() > 1 << 16)
                    {
                        if let Err(e) = file.write_all(&out) {
                            failed = Some(
                                anyhow::Error::from(e)
                                    .context(format!("writing {}", live_path.display())),
                            );
                        }
                        out.clear();
                        flushed = Instant::now();
                    }
                    if finished {
                        break;
                    }
                }
                if let Some(e) = failed {
                    return Err(e.context(format!(
                        "the run's log lost its last {lost} rows after {kept}"
                    )));
                }
                let rows = spill.finish().with_context(|| {
                    format!("writing the run's log to its temporary file in {shown}")
                })?;
                Ok(Recorded { rows })
            })
            .context("cannot start the log writer")?;
        Ok((
            tap,
            Self {
                drainer,
                writer,
                done,
                path,
            },
        ))
    }

    /// Stops the threads once every row handed to the tap is written; returns what was kept.
    pub(crate) fn finish(self) -> Result<Recorded> {
        self.done.store(true, Ordering::Release);
        self.drainer
            .join()
            .map_err(|_| anyhow::anyhow!("the log's drainer panicked"))?;
        self.writer
            .join()
            .map_err(|_| anyhow::anyhow!("the log writer panicked"))?
    }

    /// The file, for removal once the full log is written.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use flexpath_core::path::Path as CartesianPath;
    use flexpath_core::plan::{plan, GridSpec, NoProgress, PlanConfig, PlanSource};
    use flexpath_core::RobotModel;
    use flexpath_report::rows::RunRows;
    use flexpath_rt::compensation::PaperCompensator;
    use flexpath_rt::control::{self, FollowingRobot, RobotIo, RobotState, RunOptions};
    use flexpath_rt::executor::{Executor, Interpolation, TimingOptions};
    use flexpath_rt::setup::OffsetKind;
    use flexpath_rt::sim;

    /// A robot that follows every command and keeps a pace of 25 cycles a millisecond (the
    /// loop's rows arrive in bursts, as from a robot whose states come late).
    struct Paced {
        robot: FollowingRobot,
        reads: u64,
    }

    impl RobotIo for Paced {
        type Error = std::convert::Infallible;

        fn read(&mut self) -> Result<RobotState, Self::Error> {
            self.reads += 1;
            if self.reads % 25 == 0 {
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            self.robot.read()
        }

        fn write(&mut self, q: &flexpath_core::Joints, finished: bool) -> Result<(), Self::Error> {
            self.robot.write(q, finished)
        }
    }

    /// Every row the loop hands to the tap comes back from the writer's file bit for bit, with
    /// the errors `cycle_error` gives it, and `run.live.csv` holds one line per row.
    #[test]
    fn the_writer_keeps_every_row_the_loop_hands_it() {
        let model = RobotModel::panda();
        let path = CartesianPath::paper_circle(4.0, 0.02).unwrap();
        let cfg = PlanConfig {
            grid: GridSpec {
                dt_s: 0.02,
                param_samples: 240,
                ..GridSpec::default()
            },
            ..PlanConfig::default()
        };
        let p = plan(&model, &path, &cfg, &mut NoProgress).unwrap().0;
        let (seq, _) = OffsetKind::from_name("random", None, 1.0, 0.005, 2.0, 3)
            .unwrap()
            .sequence(p.head())
            .unwrap();
        let q0 = p.nodes[p.start as usize].q;
        let dir = tempfile::tempdir().unwrap();
        let (tap, live) =
            super::LiveLog::start(dir.path(), model.clone(), p.head().clone()).unwrap();
        let options = RunOptions {
            tap: Some(tap.clone()),
            ..RunOptions::default()
        };
        let mut exec =
            Executor::with_options(&p, Interpolation::Joint, &TimingOptions::default()).unwrap();
        let mut comp = PaperCompensator::new(model.limits(), q0);
        let mut robot = Paced {
            robot: FollowingRobot::new(q0),
            reads: 0,
        };
        let out = control::run(
            &mut exec,
            model.limits(),
            &mut comp,
            &mut robot,
            &mut sim::sequence(&seq),
            &std::sync::atomic::AtomicBool::new(false),
            &options,
        );
        assert!(out.log.len() > 4000, "{}", out.log.len());
        let recorded = live.finish().unwrap();
        assert_eq!(tap.dropped(), 0);
        assert_eq!(recorded.rows.len(), out.log.len());
        let mut k = 0;
        recorded
            .rows
            .visit(&mut |c, e| {
                // Debug prints every value (NaN included, where there is no force) exactly.
                assert_eq!(format!("{c:?}"), format!("{:?}", out.log[k]), "row {k}");
                let want = flexpath_report::run::cycle_error(p.head(), &model, c);
                assert_eq!(format!("{e:?}"), format!("{want:?}"), "row {k}");
                k += 1;
            })
            .unwrap();
        assert_eq!(k, out.log.len());
        let csv = std::fs::read_to_string(dir.path().join(super::LIVE_CSV)).unwrap();
        assert_eq!(csv.lines().count(), out.log.len() + 1);
        // The temporary file is anonymous: nothing but run.live.csv is left in the directory.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, [super::LIVE_CSV]);
    }
}
