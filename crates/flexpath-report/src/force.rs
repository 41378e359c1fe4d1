//! The force figure: the contact force over time with the target band, for force following
//! and the position-only baseline side by side, and the offset against the skin's motion.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use flexpath_rt::sim::CycleLog;

use crate::run::io_err;
use crate::{ensure_font, Result};

/// One run drawn in the force figure.
#[derive(Debug, Clone, Copy)]
pub struct ForceRun<'a> {
    /// The legend's words.
    pub label: &'a str,
    /// What of the run the figure draws ([`ForceTrace::of_log`], [`ForceTrace::of_rows`]).
    pub trace: &'a ForceTrace,
}

/// What the force figure draws of a run, gathered in one pass over its rows: the force, the
/// offset and the skin thinned to about 3000 points, and their ranges over every cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceTrace {
    t_end_s: Option<f64>,
    force: Vec<(f64, f64)>,
    offset_mm: Vec<(f64, f64)>,
    surface_mm: Vec<(f64, f64)>,
    /// The largest finite force, N.
    force_max_n: f64,
    /// The range of the finite offsets and skin positions, mm.
    lo_mm: f64,
    hi_mm: f64,
}

impl ForceTrace {
    /// The trace of a run's log in memory.
    pub fn of_log(log: &[CycleLog]) -> Self {
        let Ok(t) = Self::of_rows(&crate::rows::InMemory::log(log));
        t
    }

    /// The trace of a run's rows.
    ///
    /// # Errors
    /// The rows could not be read.
    pub fn of_rows<R: crate::rows::RunRows + ?Sized>(
        rows: &R,
    ) -> std::result::Result<Self, R::Error> {
        let step = rows.len().div_ceil(3000).max(1);
        let mut t = Self {
            t_end_s: None,
            force: Vec::new(),
            offset_mm: Vec::new(),
            surface_mm: Vec::new(),
            force_max_n: f64::NEG_INFINITY,
            lo_mm: f64::INFINITY,
            hi_mm: f64::NEG_INFINITY,
        };
        let mut i = 0usize;
        rows.visit(&mut |c, _| {
            let (f, y, s) = (force_of(c), c.offset_m * 1e3, c.surface_m * 1e3);
            if i % step == 0 {
                for (series, v) in [
                    (&mut t.force, f),
                    (&mut t.offset_mm, y),
                    (&mut t.surface_mm, s),
                ] {
                    if v.is_finite() {
                        series.push((c.t_s, v));
                    }
                }
            }
            if f.is_finite() {
                t.force_max_n = t.force_max_n.max(f);
            }
            for v in [y, s].into_iter().filter(|v| v.is_finite()) {
                t.lo_mm = t.lo_mm.min(v);
                t.hi_mm = t.hi_mm.max(v);
            }
            t.t_end_s = Some(c.t_s);
            i += 1;
        })?;
        Ok(t)
    }
}

/// The force the figure shows: the tissue law's in simulation, else the measured one.
fn force_of(c: &CycleLog) -> f64 {
    if c.force_true_n.is_finite() {
        c.force_true_n
    } else {
        c.force_n
    }
}

const COLORS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
];

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    runs: &[ForceRun<'_>],
    target_n: f64,
    ceiling_n: f64,
    title: &str,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 18))?;
    let (top, bottom) = root.split_vertically(430);
    let t_end = runs
        .iter()
        .filter_map(|r| r.trace.t_end_s)
        .fold(0.1, f64::max);
    let f_max = runs
        .iter()
        .map(|r| r.trace.force_max_n)
        .fold(ceiling_n, f64::max)
        * 1.08;
    let mut chart = ChartBuilder::on(&top)
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .caption(
            "contact force (simulation: the tissue's; on a robot: measured)",
            ("sans-serif", 14),
        )
        .build_cartesian_2d(0.0..t_end, -0.5..f_max)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc("force [N]")
        .draw()?;
    // The target band (+-1 N) and the ceiling.
    chart.draw_series(std::iter::once(Rectangle::new(
        [(0.0, target_n - 1.0), (t_end, target_n + 1.0)],
        RGBColor(44, 160, 44).mix(0.15).filled(),
    )))?;
    chart
        .draw_series(LineSeries::new(
            [(0.0, target_n), (t_end, target_n)],
            RGBColor(44, 160, 44).stroke_width(1),
        ))?
        .label(format!("target {target_n} N (band +-1 N)"))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], RGBColor(44, 160, 44)));
    chart
        .draw_series(LineSeries::new(
            [(0.0, ceiling_n), (t_end, ceiling_n)],
            BLACK.stroke_width(1),
        ))?
        .label(format!("ceiling {ceiling_n} N"))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK));
    for (i, r) in runs.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                r.trace.force.iter().copied(),
                color.stroke_width(2),
            ))?
            .label(r.label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    // The offsets and the skin.
    let lo = runs
        .iter()
        .map(|r| r.trace.lo_mm)
        .fold(f64::INFINITY, f64::min)
        .min(-1.0);
    let hi = runs
        .iter()
        .map(|r| r.trace.hi_mm)
        .fold(f64::NEG_INFINITY, f64::max)
        .max(1.0);
    let pad = 0.08 * (hi - lo);
    let mut chart = ChartBuilder::on(&bottom)
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .caption(
            "offset along the probe axis (deeper is up) and the undeformed skin",
            ("sans-serif", 14),
        )
        .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc("along the normal [mm]")
        .draw()?;
    if let Some(r) = runs.first() {
        chart
            .draw_series(LineSeries::new(
                r.trace.surface_mm.iter().copied(),
                RGBColor(120, 120, 120).stroke_width(2),
            ))?
            .label("skin (undeformed)")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], RGBColor(120, 120, 120)));
    }
    for (i, r) in runs.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                r.trace.offset_mm.iter().copied(),
                color.stroke_width(1),
            ))?
            .label(format!("offset: {}", r.label))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()
}

/// Writes `NAME.png` and `NAME.svg` in `dir`: the contact force of `runs` over time, with the
/// target band and the ceiling, and their offsets against the skin's motion.
///
/// # Errors
/// [`crate::Error::Io`] or [`crate::Error::Draw`].
pub fn draw_force_figure(
    dir: &Path,
    name: &str,
    runs: &[ForceRun<'_>],
    target_n: f64,
    ceiling_n: f64,
    title: &str,
) -> Result<Vec<PathBuf>> {
    ensure_font();
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let mut files = Vec::new();
    png_and_svg!(files, dir, name, (1100, 760), |a| draw(
        a, runs, target_n, ceiling_n, title
    ));
    Ok(files)
}
