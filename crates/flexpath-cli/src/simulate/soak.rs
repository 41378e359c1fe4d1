//! `simulate --repeat N`: a soak. The plan runs N times in one process; each repetition is
//! summed up in one row of soak.csv (so the files grow by one short row per repetition, not by
//! the cycles), and soak.json compares the first simulated minute with the last: resident
//! memory and the 99th percentile of the per-cycle compute time.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use flexpath_rt::sim::RunResult;
use serde::Serialize;

/// Simulated seconds that make the first and the last "minute" of a soak.
const MINUTE_S: f64 = 60.0;

/// One repetition.
#[derive(Debug, Clone)]
struct Row {
    end_s: f64,
    cycles: usize,
    over_limit: u64,
    finished: bool,
    fault: bool,
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
    rss_bytes: Option<u64>,
}

/// The soak while it runs.
#[derive(Debug, Default)]
pub(crate) struct Soak {
    rows: Vec<Row>,
    simulated_s: f64,
    /// Compute times of the cycles of the first simulated minute, ns.
    first_minute_ns: Vec<u32>,
    /// Resident memory when the first minute was complete, bytes.
    rss_first_minute: Option<u64>,
    /// The newest repetitions' durations and compute times, covering at least a minute.
    recent: VecDeque<(f64, Vec<u32>)>,
}

/// What soak.json holds.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct SoakSummary {
    /// Repetitions run.
    pub(crate) repetitions: usize,
    /// Simulated time, seconds (1 kHz cycles / 1000).
    pub(crate) simulated_s: f64,
    /// Cycles run.
    pub(crate) cycles: usize,
    /// Cycles with a command over a limit, over every repetition.
    pub(crate) cycles_over_limit: u64,
    /// Repetitions that did not finish the path.
    pub(crate) not_finished: usize,
    /// Repetitions that ended with a fault.
    pub(crate) faults: usize,
    /// Resident memory after the first simulated minute, MiB (None where unknown).
    pub(crate) rss_first_minute_mib: Option<f64>,
    /// Resident memory after the last repetition, MiB.
    pub(crate) rss_end_mib: Option<f64>,
    /// The largest resident memory after any repetition, MiB.
    pub(crate) rss_max_mib: Option<f64>,
    /// Largest growth of resident memory over its value after the first minute, MiB.
    pub(crate) rss_growth_after_first_minute_mib: Option<f64>,
    /// 99th percentile of the per-cycle compute time over the first simulated minute, us.
    pub(crate) p99_first_minute_us: f64,
    /// The same over the last simulated minute (the newest repetitions covering it), us.
    pub(crate) p99_last_minute_us: f64,
    /// Their ratio (last / first).
    pub(crate) p99_ratio: f64,
    /// Size of soak.csv, bytes (a header and one row per repetition).
    pub(crate) soak_csv_bytes: u64,
}

/// The percentile `p` of `ns` (sorted in place), us.
fn percentile_us(ns: &mut [u32], p: f64) -> f64 {
    if ns.is_empty() {
        return 0.0;
    }
    ns.sort_unstable();
    let i = ((ns.len() - 1) as f64 * p).round() as usize;
    f64::from(ns[i]) * 1e-3
}

/// This process's resident memory, bytes (Linux: `VmRSS` of /proc/self/status).
fn rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

const MIB: f64 = 1024.0 * 1024.0;

impl Soak {
    pub(crate) fn new() -> Self {
        Self::default()
    }

    /// Adds one repetition: `run` and the compute time of each of its cycles, ns (its log
    /// may have been spilled).
    pub(crate) fn add(&mut self, run: &RunResult, mut ns: Vec<u32>) {
        let duration_s = ns.len() as f64 * flexpath_rt::CYCLE_S;
        // The first minute's cycles.
        if self.simulated_s < MINUTE_S {
            let want = ((MINUTE_S - self.simulated_s) / flexpath_rt::CYCLE_S).round() as usize;
            self.first_minute_ns
                .extend_from_slice(&ns[..want.min(ns.len())]);
        }
        self.simulated_s += duration_s;
        let rss = rss_bytes();
        if self.rss_first_minute.is_none() && self.simulated_s >= MINUTE_S {
            self.rss_first_minute = rss;
        }
        self.recent.push_back((duration_s, ns.clone()));
        while self.recent.len() > 1
            && self.recent.iter().skip(1).map(|(d, _)| d).sum::<f64>() >= MINUTE_S
        {
            self.recent.pop_front();
        }
        let (p50_us, p99_us, max_us) = (
            percentile_us(&mut ns, 0.5),
            percentile_us(&mut ns, 0.99),
            percentile_us(&mut ns, 1.0),
        );
        self.rows.push(Row {
            end_s: self.simulated_s,
            cycles: ns.len(),
            over_limit: run.violation_cycles,
            finished: run.finished,
            fault: run.fault.is_some(),
            p50_us,
            p99_us,
            max_us,
            rss_bytes: rss,
        });
    }

    /// Writes soak.csv and soak.json into `out` and returns the summary.
    pub(crate) fn write(self, out: &Path) -> Result<SoakSummary> {
        let mut csv = String::from(
            "repetition,end_s,cycles,cycles_over_limit,finished,fault,compute_p50_us,compute_p99_us,compute_max_us,rss_mib\n",
        );
        for (i, r) in self.rows.iter().enumerate() {
            let _ = writeln!(
                csv,
                "{},{:.3},{},{},{},{},{:.3},{:.3},{:.3},{}",
                i + 1,
                r.end_s,
                r.cycles,
                r.over_limit,
                u8::from(r.finished),
                u8::from(r.fault),
                r.p50_us,
                r.p99_us,
                r.max_us,
                r.rss_bytes
                    .map_or("nan".to_string(), |b| format!("{:.3}", b as f64 / MIB)),
            );
        }
        let csv_path = out.join("soak.csv");
        std::fs::write(&csv_path, &csv)
            .with_context(|| format!("cannot write {}", csv_path.display()))?;
        let mut last: Vec<u32> = self
            .recent
            .iter()
            .flat_map(|(_, ns)| ns.iter().copied())
            .collect();
        let mut first = self.first_minute_ns.clone();
        let (p99_first, p99_last) = (
            percentile_us(&mut first, 0.99),
            percentile_us(&mut last, 0.99),
        );
        let after_first: Vec<u64> = self
            .rows
            .iter()
            .skip_while(|r| r.end_s < MINUTE_S)
            .filter_map(|r| r.rss_bytes)
            .collect();
        let summary = SoakSummary {
            repetitions: self.rows.len(),
            simulated_s: self.simulated_s,
            cycles: self.rows.iter().map(|r| r.cycles).sum(),
            cycles_over_limit: self.rows.iter().map(|r| r.over_limit).sum(),
            not_finished: self.rows.iter().filter(|r| !r.finished).count(),
            faults: self.rows.iter().filter(|r| r.fault).count(),
            rss_first_minute_mib: self.rss_first_minute.map(|b| b as f64 / MIB),
            rss_end_mib: self
                .rows
                .last()
                .and_then(|r| r.rss_bytes)
                .map(|b| b as f64 / MIB),
            rss_max_mib: self
                .rows
                .iter()
                .filter_map(|r| r.rss_bytes)
                .max()
                .map(|b| b as f64 / MIB),
            rss_growth_after_first_minute_mib: self.rss_first_minute.map(|f| {
                after_first
                    .iter()
                    .map(|&b| b.saturating_sub(f) as f64 / MIB)
                    .fold(0.0, f64::max)
            }),
            p99_first_minute_us: p99_first,
            p99_last_minute_us: p99_last,
            p99_ratio: if p99_first > 0.0 {
                p99_last / p99_first
            } else {
                f64::NAN
            },
            soak_csv_bytes: csv.len() as u64,
        };
        let json_path = out.join("soak.json");
        std::fs::write(&json_path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("cannot write {}", json_path.display()))?;
        Ok(summary)
    }
}

impl SoakSummary {
    /// One line for the terminal.
    pub(crate) fn describe(&self) -> String {
        let mib = |v: Option<f64>| v.map_or("?".to_string(), |m| format!("{m:.1}"));
        format!(
            "soak: {} repetitions, {:.0} s simulated ({} cycles), {} over a limit, {} not finished; \
             resident memory {} MiB after the first minute, {} MiB at the end (largest growth \
             {} MiB); compute p99 {:.2} us in the first minute, {:.2} us in the last ({:.2}x); \
             wrote soak.csv ({} bytes) and soak.json",
            self.repetitions,
            self.simulated_s,
            self.cycles,
            self.cycles_over_limit,
            self.not_finished,
            mib(self.rss_first_minute_mib),
            mib(self.rss_end_mib),
            mib(self.rss_growth_after_first_minute_mib),
            self.p99_first_minute_us,
            self.p99_last_minute_us,
            self.p99_ratio,
            self.soak_csv_bytes
        )
    }

    /// Every repetition within the limits, without a fault, and finished (or, with
    /// `--stop-at`, stopped as asked).
    pub(crate) fn ok(&self, stopped_as_asked: bool) -> bool {
        self.cycles_over_limit == 0
            && self.faults == 0
            && (self.not_finished == 0 || stopped_as_asked)
    }
}
