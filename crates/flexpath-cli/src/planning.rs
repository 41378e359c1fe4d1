//! `flexpath plan` and `flexpath verify`.

use std::path::Path as FsPath;

use anyhow::{bail, Context, Result};
use flexpath_core::ik::Branch;
use flexpath_core::path::Path;
use flexpath_core::plan::{
    self, Branches, GridSpec, Plan, PlanConfig, PlanHead, PlanStats, PolicyRule, Progress,
    StreamedPlan,
};
use flexpath_core::verify::{verify_blocks, Violation};
use flexpath_core::RobotModel;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::args::{
    BranchesArg, CollisionArgs, GridArgs, MapArgs, MapColorArg, PathSelect, PlanArgs, PolicyArg,
    VerifyArgs,
};
use flexpath_core::collision::scene::Scene;
use flexpath_core::plan::CollisionSetup;

/// The collision checker of a run: `--scene` (the plan must keep it: checked here unless the
/// plan was made with the same scene and at least that clearance) or the plan's own.
/// The scene a run's view draws: `--scene FILE`, else the plan's own.
pub(crate) fn scene_spec_for_run(
    plan: &PlanHead,
    a: &crate::args::SceneCheckArgs,
) -> Result<Option<flexpath_core::collision::scene::SceneSpec>> {
    Ok(match &a.scene {
        Some(file) => Some(load_scene(file)?.spec().clone()),
        None => plan.collision.as_ref().and_then(|c| c.scene.clone()),
    })
}

/// `whole` gives the plan's every node, for a check against another scene (a streamed plan is
/// read whole for it).
pub(crate) fn run_checker(
    plan: &PlanHead,
    model: &RobotModel,
    a: &crate::args::SceneCheckArgs,
    plan_file: &FsPath,
) -> Result<Option<flexpath_core::collision::Checker>> {
    let scene = a.scene.as_deref().map(load_scene).transpose()?;
    let Some((setup, new)) =
        plan::PlanCollision::for_run(plan.collision.as_ref(), scene, a.clearance)
            .context("the plan file's scene")?
    else {
        return Ok(None);
    };
    let checker = setup.checker(model)?;
    if let (true, Some(file)) = (new, &a.scene) {
        // Every node and edge against the new scene, the file read a block at a time (a
        // version 1 file whole).
        let clash = match plan::PlanBlocks::open(plan_file) {
            Ok(mut blocks) => plan::check_nodes_against(&mut blocks, &checker),
            Err(plan::file::PlanFileError::Version { found: 1 }) => {
                load_plan(plan_file)?.check_against(&checker)
            }
            Err(e) => return Err(e).with_context(|| format!("plan file {}", plan_file.display())),
        };
        if let Err(clash) = clash {
            bail!(
                "the plan was not made for scene {} (clearance {:.3} m): {clash}.\n  Plan again with `flexpath plan --scene {}`",
                file.display(),
                setup.options.clearance_m,
                file.display()
            );
        }
    }
    Ok(Some(checker))
}

/// Reads a scene file.
pub(crate) fn load_scene(path: &FsPath) -> Result<Scene> {
    let (text, _) = crate::read_text_file(path, "scene file")?;
    let scene = Scene::parse(&text, &path.display().to_string())?;
    for w in scene.warnings() {
        eprintln!("warning: scene {}: {w}", path.display());
    }
    Ok(scene)
}

/// The collision checking the flags ask for: a scene, and self-collision unless turned off
/// (for robots with collision geometry); `None` when nothing is checked.
pub(crate) fn collision_setup(
    a: &CollisionArgs,
    robot: &RobotModel,
) -> Result<Option<CollisionSetup>> {
    let scene = a.scene.as_deref().map(load_scene).transpose()?;
    Ok(CollisionSetup::for_robot(
        robot,
        scene,
        a.clearance,
        !a.no_self_collision,
        a.tube,
    )?)
}

/// A progress bar on stderr (drawn only when stderr is a terminal).
#[derive(Debug, Default)]
pub(crate) struct Bar {
    bar: Option<ProgressBar>,
}

impl Progress for Bar {
    fn start(&mut self, stage: &'static str, total: u64) {
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template(
                "{msg:>28} [{bar:40}] {pos}/{len} points ({elapsed}, eta {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_message(stage);
        self.bar = Some(bar);
    }
    fn advance(&mut self, done: u64) {
        if let Some(b) = &self.bar {
            b.set_position(done);
        }
    }
    fn finish(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}

pub(crate) fn load_path(sel: &PathSelect, dt_s: f64) -> Result<Path> {
    if sel.path == "paper-circle" {
        let center = match &sel.circle_center {
            None => flexpath_core::path::PAPER_CIRCLE_CENTER_M,
            Some(c) => match c[..] {
                [x, y, z] => [x, y, z],
                _ => anyhow::bail!("--circle-center needs three numbers x,y,z in metres"),
            },
        };
        return Path::paper_circle_with(sel.tmax, dt_s, center, sel.probe_turns)
            .context("built-in path paper-circle");
    }
    let p = FsPath::new(&sel.path);
    let (text, is_json) = crate::read_text_file(p, "path file")?;
    let path = if is_json {
        Path::from_json_str(&text)
    } else {
        Path::from_csv_str(&text)
    };
    path.with_context(|| format!("path file {}", p.display()))
}

pub(crate) fn grid_spec(g: &GridArgs) -> Result<GridSpec> {
    let [lo, hi] = g.offset_range[..] else {
        bail!("--offset-range needs two numbers `ymin,ymax` (metres)");
    };
    let branches = match g.branches {
        BranchesArg::All => Branches::All,
        BranchesArg::Single => Branches::Single(
            Branch::from_label(&g.branch)
                .with_context(|| format!("--branch `{}` is not a label like A-B+C+", g.branch))?,
        ),
    };
    Ok(GridSpec {
        dt_s: g.dt,
        param_samples: g.param_samples,
        offset_min_m: lo,
        offset_max_m: hi,
        offset_steps: g.offset_steps,
        branches,
        singularity_threshold: g.singularity_threshold,
        braking_margins: !g.no_braking_margins,
        velocity_scale: g.velocity_scale,
    })
}

/// Peak resident memory of this process, bytes (Linux; `None` elsewhere).
pub(crate) fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

#[derive(Debug, Serialize)]
pub(crate) struct PlanSummary {
    #[serde(flatten)]
    pub(crate) plan: flexpath_core::plan::PlanSummary,
    pub(crate) stats: PlanStats,
    pub(crate) ik_ratio: f64,
    pub(crate) peak_rss_mib: Option<f64>,
    pub(crate) plan_file: String,
    pub(crate) plan_file_bytes: u64,
}

pub(crate) fn summary(plan: &PlanHead, stats: &PlanStats, out: &FsPath, bytes: u64) -> PlanSummary {
    PlanSummary {
        plan: plan.summary(),
        stats: stats.clone(),
        ik_ratio: stats.ik_ratio(),
        peak_rss_mib: peak_rss_bytes().map(|b| b as f64 / (1024.0 * 1024.0)),
        plan_file: out.display().to_string(),
        plan_file_bytes: bytes,
    }
}

pub(crate) fn print_summary(summary: &PlanSummary) {
    let s = &summary.plan;
    println!(
        "plan: {} ({} bytes)",
        summary.plan_file, summary.plan_file_bytes
    );
    println!(
        "  grid: {} points x {} {} samples x {} offsets of {:.3} mm, branches {}, policy {:?}",
        s.path_points,
        s.param_samples,
        s.param,
        2 * s.offset_steps + 1,
        s.offset_step_mm,
        s.branches,
        s.policy
    );
    println!(
        "  d = {} offset steps{} = {:.3} mm per {} ms step = {:.1} mm/s{}",
        s.d,
        if s.d != s.d_max {
            format!(" (d_max = {} at another start)", s.d_max)
        } else {
            String::new()
        },
        s.d_mm_per_step,
        (s.dt_s * 1e3).round(),
        s.d_mm_per_s,
        if s.saturated {
            " (saturated: any jump across the whole range)"
        } else {
            ""
        }
    );
    let st = &summary.stats;
    println!(
        "  nodes: {} built, {} live (L >= 0), {} kept in the plan",
        st.nodes_built, st.nodes_live, st.nodes_kept
    );
    println!(
        "  time: {:.2} s total = {:.2} s backward (IK {:.2} s, DP {:.2} s, storing live nodes {:.2} s) + {:.2} s forward; total / IK = {:.2}",
        st.total_s,
        st.backward_s,
        st.ik_s,
        st.dp_s,
        st.store_s,
        st.forward_s,
        summary.ik_ratio
    );
    if st.collision_records > 0 {
        println!(
            "  collision checking: distances of {} configurations (part of IK); {} edges needed the full certificate ({:.2} s, part of DP; the rest passed the quick test)",
            st.collision_records, st.edges_full, st.edge_full_s
        );
    }
    if let Some(m) = summary.peak_rss_mib {
        println!("  peak resident memory: {m:.0} MiB");
    }
}

/// Below these shares of the parameter joint's velocity limit that an edge can use, `plan`
/// warns, or notes it (see `plan::param_velocity_use`).
const PARAM_SHARE_WARNING: f64 = 0.5;
const PARAM_SHARE_NOTE: f64 = 0.8;

fn param_use_text(u: &plan::ParamVelocityUse, grid: &GridSpec) -> String {
    let q = u.joint + 1;
    let frozen = if u.window == 0 {
        format!("q{q} cannot change along the path: ")
    } else {
        String::new()
    };
    format!(
        "{frozen}with {} samples of q{q} ({:.5} rad apart) an edge moves q{q} by at most {} sample(s) per \
         {} ms: {:.0} % of its velocity limit ({:.5} rad per step); --samples {} would allow {:.1} %",
        grid.param_samples,
        u.spacing_rad,
        u.window,
        grid.dt_s * 1e3,
        100.0 * u.share,
        u.step_rad,
        u.suggested_samples,
        100.0 * u.suggested_share
    )
}

pub(crate) fn run_plan(a: &PlanArgs, robot: &RobotModel) -> Result<()> {
    let grid = grid_spec(&a.grid)?;
    let path = load_path(&a.path, grid.dt_s)?;
    let start_q = match &a.start_q {
        None => None,
        Some(v) => Some(
            <[f64; 7]>::try_from(v.as_slice())
                .map_err(|_| anyhow::anyhow!("--start-q needs 7 numbers, got {}", v.len()))?,
        ),
    };
    let config = PlanConfig {
        grid,
        policy: match a.policy {
            PolicyArg::MinMotion => PolicyRule::MinMotion,
            PolicyArg::MaxL => PolicyRule::MaxL,
            PolicyArg::SmoothQ7 => PolicyRule::SmoothQ7,
        },
        start_q,
        collision: collision_setup(&a.collision, robot)?,
        layer_memory_bytes: Some(a.max_memory.saturating_mul(1 << 20)),
    };
    if let Some(u) = plan::param_velocity_use(robot, &config.grid)? {
        if u.share < PARAM_SHARE_WARNING {
            eprintln!("warning: {}", param_use_text(&u, &config.grid));
        } else if u.share < PARAM_SHARE_NOTE {
            eprintln!("note: {}", param_use_text(&u, &config.grid));
        }
    }
    let mut bar = Bar::default();
    // Into a temporary file beside the output, renamed over it once whole: a failed plan (a
    // full disk, Ctrl-C) leaves an existing plan file as it was.
    let dir = match a.out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let mut builder = tempfile::Builder::new();
    builder.prefix(".flexpath-plan-").suffix(".tmp");
    // A plan file as any other file the user writes (the umask applies), not owner-only.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let tmp = builder
        .tempfile_in(&dir)
        .with_context(|| format!("cannot write {} (in {})", a.out.display(), dir.display()))?;
    // Block by block as the forward pass finishes them: the plan is never whole in memory.
    let (head, stats, bytes) = plan::plan_to_file(
        robot,
        &path,
        &config,
        &mut bar,
        std::io::BufWriter::new(tmp.as_file()),
    )
    .with_context(|| format!("cannot write {}", a.out.display()))?;
    if let Some(p) = &a.export_json {
        // The JSON export from the file just written, a block of nodes at a time.
        let mut blocks = plan::PlanBlocks::open(tmp.path())
            .with_context(|| format!("cannot read back {}", a.out.display()))?;
        let f =
            std::fs::File::create(p).with_context(|| format!("cannot write {}", p.display()))?;
        let mut out = std::io::BufWriter::new(f);
        plan::write_export(&mut blocks, &mut out)
            .and_then(|()| std::io::Write::flush(&mut out).map_err(|e| e.to_string()))
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    tmp.persist(&a.out)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    let plan = head;
    let s = summary(&plan, &stats, &a.out, bytes);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print_summary(&s);
    }
    if plan.d == 0 {
        eprintln!(
            "warning: d = 0: the path can be followed, but the offset can never change; \
             see `flexpath map` and try a smaller sampling interval or offset step"
        );
    }
    Ok(())
}

pub(crate) fn load_plan(path: &FsPath) -> Result<Plan> {
    let bytes =
        std::fs::read(path).with_context(|| format!("cannot read plan file {}", path.display()))?;
    Plan::from_bytes(&bytes).with_context(|| format!("plan file {}", path.display()))
}

/// Opens a plan file to be read through a window of layers (its memory does not grow with the
/// path); a version 1 file, which cannot be, is read whole. For a `robot`, the executor never
/// waits for the window (it stops along the path if the reader falls behind).
pub(crate) fn open_plan(path: &FsPath, robot: bool) -> Result<PlanFile> {
    let options = if robot {
        // A robot never waits for the reader: 4 s of path read ahead, 1 s needed.
        plan::StreamOptions::default()
    } else {
        // A simulation waits for it (it has no deadline), so less is read ahead.
        plan::StreamOptions {
            read_ahead_s: 2.0,
            wait_for_reader: true,
            ..plan::StreamOptions::default()
        }
    };
    open_plan_with(path, options)
}

/// [`open_plan`] to follow the zero-offset policy (`view`, `mcap`): a small window, waited for.
pub(crate) fn open_plan_to_walk(path: &FsPath) -> Result<PlanFile> {
    open_plan_with(
        path,
        plan::StreamOptions {
            read_ahead_s: 0.2,
            min_ahead_s: 0.1,
            wait_for_reader: true,
            ..plan::StreamOptions::default()
        },
    )
}

fn open_plan_with(path: &FsPath, options: plan::StreamOptions) -> Result<PlanFile> {
    match StreamedPlan::open_with(path, options) {
        Ok(p) => Ok(PlanFile::Streamed(p)),
        Err(plan::file::PlanFileError::Version { found: 1 }) => {
            Ok(PlanFile::Whole(load_plan(path)?))
        }
        Err(e) => Err(e).with_context(|| format!("plan file {}", path.display())),
    }
}

/// A plan file as a run reads it.
pub(crate) enum PlanFile {
    /// Through a window of layers.
    Streamed(StreamedPlan),
    /// Whole (a version 1 file).
    Whole(Plan),
}

impl PlanFile {
    /// How it was read, in words: the window's size and the blocks read (a streamed plan).
    pub(crate) fn describe(&self) -> String {
        match self {
            Self::Streamed(p) => {
                use plan::PlanSource as _;
                let mut s = format!(
                    "through a window of {} of its {} node blocks ({} blocks read)",
                    p.window_blocks(),
                    p.node_count().div_ceil(65_536),
                    p.blocks_read()
                );
                if let Some(f) = p.window_fault() {
                    s.push_str(&format!("; the reader stopped: {f}"));
                }
                s
            }
            Self::Whole(_) => "whole (a version 1 file)".into(),
        }
    }

    /// Where the executor looks up the nodes.
    pub(crate) fn source(&self) -> &dyn plan::PlanSource {
        match self {
            Self::Streamed(p) => p,
            Self::Whole(p) => p,
        }
    }
}

impl std::ops::Deref for PlanFile {
    type Target = PlanHead;
    fn deref(&self) -> &PlanHead {
        self.source().head()
    }
}

pub(crate) fn run_verify(a: &VerifyArgs) -> Result<bool> {
    // A version 2 file is checked, then read a block at a time: the memory does not grow
    // with the plan's nodes. A version 1 file is read whole.
    let mut bar = Bar::default();
    let verdict = match plan::PlanBlocks::open(&a.plan) {
        Ok(mut blocks) => verify_blocks(&mut blocks, &mut bar),
        Err(plan::file::PlanFileError::Version { found: 1 }) => {
            verify_blocks(&mut load_plan(&a.plan)?.blocks(), &mut bar)
        }
        Err(e) => return Err(e).with_context(|| format!("plan file {}", a.plan.display())),
    };
    // (Nothing cancels the bar: the verdict is always there.)
    let verdict = verdict.and_then(|r| {
        r.ok_or_else(|| Violation {
            node: 0,
            i: 0,
            k: 0,
            what: "the check was stopped".into(),
        })
    });
    match verdict {
        Ok(r) => {
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "verified {}: d = {}; {} nodes reached from the start, {} edges (every next offset \
                     within d of every node) within the velocity limits (largest step {:.1} % of the limit), \
                     FK error at most {:.2e} m / {:.2e} rad, all joints inside the enforced limits",
                    a.plan.display(),
                    r.d,
                    r.nodes_checked,
                    r.edges_checked,
                    100.0 * r.max_velocity_ratio,
                    r.max_position_error_m,
                    r.max_rotation_error_rad
                );
                if let Some(m) = r.min_clearance_m {
                    println!(
                        "  clearance: every node at least {:.4} m from the scene (closest: {}); {} edges certified collision-free",
                        m,
                        r.min_clearance_at.as_deref().unwrap_or("-"),
                        r.edges_certified
                    );
                }
                if let Some(m) = r.min_self_distance_m {
                    println!("  self-collision: closest pair of capsules {m:.4} m apart");
                }
                if r.nodes_unreached > 0 {
                    println!(
                        "note: {} nodes in the file are not reachable from the start",
                        r.nodes_unreached
                    );
                }
            }
            Ok(true)
        }
        Err(v) => {
            eprintln!("flexpath verify: {}: {v}", a.plan.display());
            Ok(false)
        }
    }
}

pub(crate) fn run_map(a: &MapArgs, robot: &RobotModel) -> Result<()> {
    let grid = grid_spec(&a.grid)?;
    let path = load_path(&a.path, grid.dt_s)?;
    let with_l = matches!(a.color, MapColorArg::L);
    let mut bar = Bar::default();
    let collision = collision_setup(&a.collision, robot)?;
    let map = plan::feasibility_map(robot, &path, &grid, collision.as_ref(), with_l, &mut bar)?;
    let color = if with_l {
        flexpath_report::map::MapColor::L
    } else {
        flexpath_report::map::MapColor::Branches
    };
    let files = flexpath_report::map::draw_feasibility(&map, color, &a.out_dir)?;
    let cells = map.branch_count.len();
    let with_node = map.branch_count.iter().filter(|&&c| c > 0).count();
    println!(
        "feasibility map: {with_node} of {cells} grid cells ({:.1} %) have an IK node",
        100.0 * with_node as f64 / cells as f64
    );
    for f in files {
        println!("  wrote {}", f.display());
    }
    Ok(())
}
