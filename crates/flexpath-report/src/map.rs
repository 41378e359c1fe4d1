//! Feasibility maps: where IK nodes exist over (t, parameter) at zero offset (the paper's
//! Fig. 3; the parameter is q7 for Franka, psi for KUKA LBR) and over (t, y, parameter) as slices at several offsets (Fig. 4), coloured by the number of branches
//! or by the DP's `L`.

use std::path::{Path, PathBuf};

use flexpath_core::plan::FeasibilityMap;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;

use crate::{ensure_font, Error, Result};

/// What the colour of a cell shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapColor {
    /// Number of IK branches with a node (white: none).
    Branches,
    /// Best `L` of the cell's nodes (white: no node, grey: `L = -1`).
    L,
}

const MAX_T_BINS: usize = 400;
const MAX_Q7_BINS: usize = 180;

/// The value of a cell whose IK solutions were all removed by collision checking.
const COLLISION: i32 = i32::MIN;
/// Its colour.
const COLLISION_RGB: RGBColor = RGBColor(215, 48, 39);

/// One binned slice: `value[tb][qb]`, `None` for no node.
struct Slice {
    values: Vec<Vec<Option<i32>>>,
    t_edges: Vec<f64>,
    q_edges: Vec<f64>,
}

fn bin_slice(map: &FeasibilityMap, kk: usize, color: MapColor) -> Slice {
    let (nt, m) = (map.times_s.len(), map.param_values_rad.len());
    let tb = nt.min(MAX_T_BINS);
    let qb = m.min(MAX_Q7_BINS);
    let mut values = vec![vec![None; qb]; tb];
    for i in 0..nt {
        let bi = i * tb / nt;
        for j in 0..m {
            let bj = j * qb / m;
            let c = map.cell(i, kk, j);
            let count = map.branch_count[c];
            if count == 0 {
                if map.collision_removed.get(c).copied().unwrap_or(false) {
                    let slot = &mut values[bi][bj];
                    slot.get_or_insert(COLLISION);
                }
                continue;
            }
            let v = match (color, &map.max_l) {
                (MapColor::L, Some(l)) => i32::from(l[c]),
                _ => i32::from(count),
            };
            let slot = &mut values[bi][bj];
            *slot = Some(slot.map_or(v, |old: i32| old.max(v)));
        }
    }
    let half_dt = if nt > 1 {
        0.5 * (map.times_s[1] - map.times_s[0])
    } else {
        0.5
    };
    let (t0, t1) = (map.times_s[0] - half_dt, map.times_s[nt - 1] + half_dt);
    let half_dq = 0.5 * (map.param_values_rad[1] - map.param_values_rad[0]);
    let (q0, q1) = (
        map.param_values_rad[0] - half_dq,
        map.param_values_rad[m - 1] + half_dq,
    );
    Slice {
        values,
        t_edges: (0..=tb)
            .map(|b| t0 + (t1 - t0) * b as f64 / tb as f64)
            .collect(),
        q_edges: (0..=qb)
            .map(|b| q0 + (q1 - q0) * b as f64 / qb as f64)
            .collect(),
    }
}

/// The colour scale: (value range, colour of a value). The range is that of the values that
/// occur (`L` from -1, grey, to its largest before the last point, whose nodes all have the
/// saturation `2o` by definition; branches from 1 to the most), so that the colours separate
/// the nodes even when `d` is small. Larger values (the last point) get the top colour.
fn palette(map: &FeasibilityMap, color: MapColor) -> (i32, i32, impl Fn(i32) -> RGBColor) {
    let layer = map.offsets_m.len() * map.param_values_rad.len();
    let (lo, hi) = match (color, &map.max_l) {
        (MapColor::L, Some(l)) => {
            let before_last = &l[..l.len().saturating_sub(layer).max(l.len().min(layer))];
            (
                -1,
                before_last
                    .iter()
                    .copied()
                    .max()
                    .map_or(0, i32::from)
                    .max(0),
            )
        }
        _ => (
            1,
            map.branch_count
                .iter()
                .copied()
                .max()
                .map_or(1, i32::from)
                .max(1),
        ),
    };
    let f = move |v: i32| {
        if v == COLLISION {
            COLLISION_RGB
        } else if v < 0 {
            RGBColor(170, 170, 170)
        } else {
            let x = if hi > lo.max(0) {
                (v - lo.max(0)) as f64 / (hi - lo.max(0)) as f64
            } else {
                1.0
            };
            ViridisRGB::get_color(x.clamp(0.0, 1.0))
        }
    };
    (lo, hi, f)
}

fn draw_err<E: std::fmt::Debug>(path: &Path) -> impl Fn(E) -> Error + '_ {
    move |e| Error::Draw {
        path: path.to_path_buf(),
        message: format!("{e:?}"),
    }
}

fn draw_slice<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    slice: &Slice,
    title: &str,
    y_desc: &str,
    colour: &dyn Fn(i32) -> RGBColor,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (t0, t1) = (slice.t_edges[0], slice.t_edges[slice.t_edges.len() - 1]);
    let (q0, q1) = (slice.q_edges[0], slice.q_edges[slice.q_edges.len() - 1]);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(t0..t1, q0..q1)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("t [s]")
        .y_desc(y_desc)
        .label_style(("sans-serif", 13))
        .draw()?;
    chart.draw_series(slice.values.iter().enumerate().flat_map(|(bi, row)| {
        row.iter().enumerate().filter_map(move |(bj, v)| {
            v.map(|v| {
                Rectangle::new(
                    [
                        (slice.t_edges[bi], slice.q_edges[bj]),
                        (slice.t_edges[bi + 1], slice.q_edges[bj + 1]),
                    ],
                    colour(v).filled(),
                )
            })
        })
    }))?;
    Ok(())
}

fn draw_colorbar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    lo: i32,
    hi: i32,
    label: &str,
    colour: &dyn Fn(i32) -> RGBColor,
    with_collision: bool,
    top_plus: bool,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (w, h) = area.dim_in_pixel();
    let steps = (hi - lo + 1).max(1);
    let top = 40i32;
    let legend = if with_collision { 36 } else { 0 };
    let bar_h = (h as i32 - 2 * top - legend).max(steps);
    let cell = bar_h / steps;
    area.draw(&Text::new(label.to_string(), (4, 12), ("sans-serif", 14)))?;
    for (n, v) in (lo..=hi).rev().enumerate() {
        let y = top + n as i32 * cell;
        area.draw(&Rectangle::new(
            [(8, y), (28, y + cell)],
            colour(v).filled(),
        ))?;
        area.draw(&Text::new(
            if v == hi && top_plus {
                format!("{v}+")
            } else {
                v.to_string()
            },
            (34, y + cell / 2 - 6),
            ("sans-serif", 13),
        ))?;
    }
    if with_collision {
        let y = top + steps * cell + 12;
        area.draw(&Rectangle::new(
            [(8, y), (28, y + 16)],
            COLLISION_RGB.filled(),
        ))?;
        area.draw(&Text::new("collides", (34, y + 2), ("sans-serif", 13)))?;
    }
    let _ = w;
    Ok(())
}

fn render<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    map: &FeasibilityMap,
    color: MapColor,
    slices: &[usize],
    title: &str,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let (lo, hi, colour) = palette(map, color);
    let (w, _) = root.dim_in_pixel();
    let (main, bar) = root.split_horizontally(w.saturating_sub(90));
    let main = main.titled(title, ("sans-serif", 22))?;
    let cols = if slices.len() > 1 { 2 } else { 1 };
    let rows = slices.len().div_ceil(cols);
    let panels = main.split_evenly((rows, cols));
    for (panel, &kk) in panels.iter().zip(slices) {
        let slice = bin_slice(map, kk, color);
        let t = format!("offset y = {:+.1} mm", map.offsets_m[kk] * 1e3);
        let y_desc = format!("{} [rad]", map.param_name);
        draw_slice(panel, &slice, &t, &y_desc, &colour)?;
    }
    let label = match (color, &map.max_l) {
        (MapColor::L, Some(_)) => "L",
        _ => "branches",
    };
    let with_collision = map.collision_removed.iter().any(|&c| c);
    let top_plus = match (color, &map.max_l) {
        (MapColor::L, Some(l)) => l.iter().any(|&v| i32::from(v) > hi),
        _ => false,
    };
    draw_colorbar(&bar, lo, hi, label, &colour, with_collision, top_plus)?;
    root.present()?;
    Ok(())
}

/// Writes `fig3_feasibility_t_q7.{png,svg}` (zero offset) and
/// `fig4_feasibility_t_y_q7.{png,svg}` (five offset slices) into `out_dir`; returns the files.
///
/// # Errors
/// [`Error::Io`] or [`Error::Draw`] naming the file.
pub fn draw_feasibility(
    map: &FeasibilityMap,
    color: MapColor,
    out_dir: &Path,
) -> Result<Vec<PathBuf>> {
    ensure_font();
    std::fs::create_dir_all(out_dir).map_err(|source| Error::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let n_off = map.offsets_m.len();
    let o = n_off / 2;
    let mut slices: Vec<usize> = vec![0, o / 2, o, o + o.div_ceil(2), n_off - 1];
    slices.dedup();
    let what = match (color, &map.max_l) {
        (MapColor::L, Some(_)) => "best L of the nodes",
        _ => "number of IK branches with a node",
    };
    let mut written = Vec::new();
    let pn = map.param_name;
    for (name, sl, size, title) in [
        (
            "fig3_feasibility_t_q7",
            vec![o],
            (1000u32, 560u32),
            if map.offsets_m[o].abs() < 1e-12 {
                format!("IK existence over (t, {pn}) at zero offset: {what}")
            } else {
                format!(
                    "IK existence over (t, {pn}) at the start offset {:+.1} mm: {what}",
                    map.offsets_m[o] * 1e3
                )
            },
        ),
        (
            "fig4_feasibility_t_y_q7",
            slices.clone(),
            (1300, 1100),
            format!("IK existence over (t, y, {pn}), slices at five offsets: {what}"),
        ),
    ] {
        let png = out_dir.join(format!("{name}.png"));
        render(
            BitMapBackend::new(&png, size).into_drawing_area(),
            map,
            color,
            &sl,
            &title,
        )
        .map_err(draw_err(&png))?;
        let svg = out_dir.join(format!("{name}.svg"));
        render(
            SVGBackend::new(&svg, size).into_drawing_area(),
            map,
            color,
            &sl,
            &title,
        )
        .map_err(draw_err(&svg))?;
        written.push(png);
        written.push(svg);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two points, one offset, two parameter samples: cells 0-1 the first point, 2-3 the
    /// last.
    fn map_with(l: Vec<i8>, branches: Vec<u8>) -> FeasibilityMap {
        FeasibilityMap {
            times_s: vec![0.0, 0.01],
            offsets_m: vec![0.0],
            param_values_rad: vec![0.0, 0.1],
            param_name: "q7",
            branch_count: branches,
            max_l: Some(l),
            collision_removed: vec![false; 4],
        }
    }

    #[test]
    fn the_colour_scale_spans_the_values_that_occur() {
        // d of 1-3 on a grid whose saturation 2o is 20 (the last point's nodes): the scale
        // ends at 3, not 20, so the nodes of L = 0 and L = 3 get the two ends of the palette.
        let m = map_with(vec![0, 3, 20, 20], vec![0, 1, 2, 2]);
        let (lo, hi, c) = palette(&m, MapColor::L);
        assert_eq!((lo, hi), (-1, 3));
        assert_eq!(c(0), ViridisRGB::get_color(0.0));
        assert_eq!(c(3), ViridisRGB::get_color(1.0));
        assert_eq!(c(20), ViridisRGB::get_color(1.0));
        assert_eq!(c(-1), RGBColor(170, 170, 170));
        let (lo, hi, _) = palette(&m, MapColor::Branches);
        assert_eq!((lo, hi), (1, 2));
        // Nothing live: the scale still has a top.
        let (_, hi, _) = palette(&map_with(vec![-1; 4], vec![0; 4]), MapColor::L);
        assert_eq!(hi, 0);
    }
}
