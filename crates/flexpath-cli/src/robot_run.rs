//! `flexpath run` (a plan on a Franka arm over FCI) and `flexpath send-offsets`.

use std::io::{BufRead, IsTerminal, Write};
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use flexpath_core::kinematics::fk_tool;
use flexpath_core::plan::PlanHead;
use flexpath_core::RobotModel;
use flexpath_franka::Arm;
use flexpath_report::rows::RunRows;
use flexpath_report::run::{
    draw_run_rows, summary_of_rows, write_csv_rows, ErrorStats, RunSummary, StatsAcc,
};
use flexpath_rt::control::{OffsetSource, RunOptions, StopReason};
use flexpath_rt::executor::{Executor, Offset};
use flexpath_rt::sim::{self, RunResult};
use flexpath_rt::udp::{
    parse_udp_url, unix_now_ns, Datagram, ForceDatagram, UdpForce, UdpOffsets, UdpStats,
};
use serde::Serialize;

use crate::args::{RunArgs, SendOffsetsArgs};

/// `summary.json` of a run on the robot: the simulation's summary plus what only a robot has.
#[derive(Debug, Serialize)]
struct RobotRunSummary {
    #[serde(flatten)]
    summary: RunSummary,
    /// The robot's error, if it reported one.
    robot_error: Option<String>,
    /// The robot's address and model.
    robot_ip: String,
    robot: String,
    /// Largest |measured q (cycle k) - commanded q (cycle k - 1)| per joint, rad.
    tracking_max_rad: [f64; 7],
    /// Cartesian error of the flange computed (with flexpath's FK) from the measured joints,
    /// against the expected adjusted path one cycle earlier: before a stop request (the whole
    /// run if there was none) and from the request to rest.
    measured_error: ErrorStats,
    measured_error_stopping: Option<ErrorStats>,
    /// Rows of the run's log dropped because its writer was not scheduled in time (0: the
    /// log is whole; otherwise `run.csv` and the statistics lack them).
    log_rows_dropped: u64,
    /// Live-offset counters (for `udp://` offsets).
    udp: Option<UdpStats>,
    /// Cycles the robot reported lost (states more than 1 ms apart).
    lost_cycles: u64,
    /// The longest gap between two states by the robot's cycle count, ms (above
    /// --max-link-gap-ms the run stops along the path).
    longest_link_gap_ms: f64,
    /// The longest time between two states by the clock, ms (above --max-state-interval-ms
    /// the run stops along the path).
    longest_state_interval_ms: f64,
    /// The move to the start: duration and largest joint distance.
    move_to_start_s: f64,
    move_to_start_rad: f64,
}

pub(crate) fn run_robot(a: &RunArgs) -> Result<bool> {
    run_robot_inner(a).map_err(|e| with_realtime_hint(e, a.no_realtime))
}

/// libfranka's real-time errors ("Running kernel does not have realtime capabilities",
/// "unable to set realtime scheduling") say what is missing but not what to do; add it.
fn with_realtime_hint(e: anyhow::Error, no_realtime: bool) -> anyhow::Error {
    let text = format!("{e:#}").to_lowercase();
    if !no_realtime && (text.contains("realtime") || text.contains("real-time")) {
        e.context(
            "real-time scheduling is not available on this machine. A real arm needs a real-time \
             kernel (PREEMPT_RT) and permission for real-time priority (see libfranka's \
             installation guide); for a simulator such as franka-sim, pass --no-realtime",
        )
    } else {
        e
    }
}

fn run_robot_inner(a: &RunArgs) -> Result<bool> {
    // Read through a window of layers ahead of the arm (the loop never waits for it: if the
    // reader falls behind, or the file changes, the arm stops along the path).
    let file = crate::planning::open_plan(&a.plan, true)?;
    let source = file.source();
    let plan: &flexpath_core::plan::PlanHead = &file;
    let model = match &a.robot {
        Some(r) => crate::load_robot(r)?,
        None => RobotModel::new(plan.robot.clone()).context("the plan's robot description")?,
    };
    plan.check_robot(&model)?;
    if !matches!(
        flexpath_core::ik::ArmIk::new(&model),
        Ok(flexpath_core::ik::ArmIk::Franka(_))
    ) {
        anyhow::bail!(
            "`flexpath run` drives Franka arms (FR3, Panda) over FCI; robot `{}` is not one. \
             For the KUKA LBR arms no open real-time client of KUKA's FRI exists, so flexpath \
             plans, verifies and simulates them (`flexpath simulate`) but does not drive them",
            model.name()
        );
    }
    let checker =
        crate::planning::run_checker(plan, &model, &a.scene, &a.plan)?.map(std::sync::Arc::new);
    if a.exec.guard_strict && checker.is_none() {
        bail!(
            "--guard-strict needs a clearance guard: a plan made with collision checking (--scene, \
             --clearance, or self-collision on an arm with capsules), or --scene FILE here"
        );
    }

    // Ctrl-C (and SIGTERM) raise a flag; the loops brake to rest when they see it.
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("cannot install the Ctrl-C handler")?;
    }

    if !(a.max_link_gap_ms.is_finite() && a.max_link_gap_ms >= 2.0) {
        bail!(
            "--max-link-gap-ms must be at least 2 ms (one lost state), got {}",
            a.max_link_gap_ms
        );
    }
    if !(a.max_state_interval_ms.is_finite() && a.max_state_interval_ms >= 2.0) {
        bail!(
            "--max-state-interval-ms must be at least 2 ms, got {}",
            a.max_state_interval_ms
        );
    }
    // Live inputs: a shared key, and the window their send times must fall in.
    let key = a.key.as_deref().map(crate::keys::load_key).transpose()?;
    let max_age =
        (a.offset_max_age_ms > 0.0).then(|| Duration::from_secs_f64(a.offset_max_age_ms * 1e-3));
    let udp_force = a.offsets.offsets == "force" && a.force_source.starts_with("udp://");
    if key.is_some() {
        if !(a.offsets.offsets.starts_with("udp://") || udp_force) {
            bail!(
                "--key authenticates live inputs over UDP: give --offsets udp://HOST:PORT, or \
                 --offsets force --force-source udp://HOST:PORT"
            );
        }
        if max_age.is_none() {
            bail!(
                "--key needs a time window: --offset-max-age-ms above 0 (a recorded datagram \
                 could otherwise be replayed later)"
            );
        }
    }
    let bind_force = |addr| match (&key, max_age) {
        (Some(k), Some(w)) => UdpForce::bind_authenticated(addr, k.clone(), w),
        _ => UdpForce::bind(addr, max_age),
    };
    let bind_offsets = |addr| match (&key, max_age) {
        (Some(k), Some(w)) => UdpOffsets::bind_authenticated(addr, k.clone(), w),
        _ => UdpOffsets::bind(addr, max_age),
    };

    // Force following: the settings, and an external sensor if one is named.
    let force = a.offsets.offsets == "force";
    let force_cfg = a.force.config();
    let mut sensor = None;
    if force {
        force_cfg.check(plan)?;
        if !(a.force_tare_s.is_finite() && a.force_tare_s > 0.0) {
            bail!(
                "--force-tare-s must be a positive number of seconds, got {}",
                a.force_tare_s
            );
        }
        if a.force_source.starts_with("udp://") {
            let addr = parse_udp_url(&a.force_source).map_err(anyhow::Error::msg)?;
            sensor = Some(
                bind_force(addr).with_context(|| format!("cannot listen for forces on {addr}"))?,
            );
        } else if a.force_source != "fci" {
            bail!(
                "--force-source must be `fci` or udp://HOST:PORT, got `{}`",
                a.force_source
            );
        }
    }

    // Offsets: live over UDP, or one of the precomputed kinds.
    let live = a.offsets.offsets.starts_with("udp://");
    let mut udp = None;
    let mut seq = Vec::new();
    let label;
    if live {
        let addr = parse_udp_url(&a.offsets.offsets).map_err(anyhow::Error::msg)?;
        let rx =
            bind_offsets(addr).with_context(|| format!("cannot listen for offsets on {addr}"))?;
        udp = Some(if a.offset_hold { rx.hold_newest() } else { rx });
        label = format!("live {}", a.offsets.offsets);
    } else if force {
        label = format!(
            "force following {} N ({})",
            force_cfg.target_n,
            if sensor.is_some() {
                a.force_source.as_str()
            } else {
                "FCI's O_F_ext_hat_K"
            }
        );
    } else {
        let (s, l) = crate::simulate::offsets_for(&a.offsets, plan)?;
        seq = s;
        label = l;
    }

    let arm = Arm::connect(&a.robot_ip, !a.no_realtime)
        .with_context(|| format!("cannot connect to the robot at {}", a.robot_ip))?;
    arm.check_plan_robot(model.name())?;
    let q_start = source.node(plan.start).context("the plan's start node")?.q;
    let now = arm.state()?;
    let (far_joint, far) = (0..7)
        .map(|c| (c, (now.q[c] - q_start[c]).abs()))
        .fold((0, 0.0), |b, x| if x.1 > b.1 { x } else { b });

    // Wait for the sensor before anything moves.
    if let Some(rx) = udp.as_mut() {
        let deadline = Instant::now() + Duration::from_secs_f64(a.wait_offsets_s.max(0.0));
        eprintln!(
            "flexpath run: waiting up to {} s for the first offset on {}",
            a.wait_offsets_s, a.offsets.offsets
        );
        while !rx.has_offset() {
            if Instant::now() > deadline || stop.load(Ordering::Relaxed) {
                bail!(
                    "no valid offset arrived on {} within {} s (received {:?}); nothing moved",
                    a.offsets.offsets,
                    a.wait_offsets_s,
                    rx.stats()
                );
            }
            rx.drain(0);
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    // Force following: the robot's reflex above the loop's ceiling, and the tare where the
    // arm stands (the probe in free air), before anything moves.
    let mut tare = ([0.0; 3], 0.0);
    if force {
        let (lower, upper) = arm.set_force_reflex(force_cfg.max_n)?;
        eprintln!(
            "flexpath run: collision reflex set to {lower:.0} N (contact) / {upper:.0} N (stop), above the force ceiling of {:.0} N",
            force_cfg.max_n
        );
        let cycles = (a.force_tare_s * 1e3).round().max(1.0) as u32;
        match sensor.as_mut() {
            None => tare.0 = arm.mean_external_force(cycles, &stop)?,
            Some(rx) => tare.1 = sensor_tare(rx, a, &stop)?,
        }
        eprintln!(
            "flexpath run: tared the force over {} s in free air: {}",
            a.force_tare_s,
            if sensor.is_some() {
                format!("{:.2} N", tare.1)
            } else {
                format!("[{:.2}, {:.2}, {:.2}] N", tare.0[0], tare.0[1], tare.0[2])
            }
        );
    }

    let (mut move_s, mut move_rad) = (0.0, 0.0);
    if far > 1e-3 {
        if !a.yes {
            confirm(&format!(
                "The arm is {far:.3} rad from the plan's start (joint {}). Move there now at {:.0} % of the limits? Type yes: ",
                far_joint + 1,
                a.move_speed * 100.0
            ))?;
        }
        let r = arm.move_to(q_start, model.limits(), a.move_speed, &stop)?;
        (move_s, move_rad) = (r.duration_s, r.distance_rad);
        eprintln!("flexpath run: moved to the start ({move_rad:.3} rad in {move_s:.1} s)");
    }

    let (mut comp, interpolation) =
        crate::simulate::compensator_for(&a.exec, &model, arm.state()?.q_d)?;
    let timing = crate::simulate::timing_for(&a.exec)?;
    let mut exec = Executor::with_options(source, interpolation, &timing)?;
    // The log on disk as the run goes: run.live.csv, for a process that does not live to
    // write run.csv, and every row with its errors in a temporary file, from which run.csv
    // and the rest are made (memory does not grow with the scan).
    let (tap, live) =
        crate::live_log::LiveLog::start(&a.out, model.clone(), PlanHead::clone(plan))?;
    let options = RunOptions {
        offset_timeout_s: a.offset_timeout_ms * 1e-3,
        guard: checker.clone(),
        guard_strict: a.exec.guard_strict,
        max_link_gap_s: a.max_link_gap_ms * 1e-3,
        max_state_interval_s: a.max_state_interval_ms * 1e-3,
        tap: Some(tap.clone()),
        ..RunOptions::default()
    };
    eprintln!(
        "flexpath run: running {} ({:.1} s, d = {}), offsets {label}; Ctrl-C stops",
        a.plan.display(),
        plan.path[plan.n()].t_s,
        plan.d
    );
    let mut counts = None;
    let outcome = if force {
        let follower = flexpath_rt::force::ForceFollower::new(plan, force_cfg, tare.0)?
            .with_normal_tare(tare.1);
        match sensor.take() {
            Some(rx) => {
                let mut src = flexpath_rt::force::ExternalForce {
                    follower,
                    sensor: rx,
                };
                let out = arm.run(
                    &mut exec,
                    model.limits(),
                    comp.as_mut(),
                    &mut src,
                    &stop,
                    &options,
                )?;
                counts = Some(src.follower.counts());
                sensor = Some(src.sensor);
                out
            }
            None => {
                let mut src = follower;
                let out = arm.run(
                    &mut exec,
                    model.limits(),
                    comp.as_mut(),
                    &mut src,
                    &stop,
                    &options,
                )?;
                counts = Some(src.counts());
                out
            }
        }
    } else {
        match udp.as_mut() {
            Some(rx) => arm.run(
                &mut exec,
                model.limits(),
                comp.as_mut(),
                rx as &mut dyn OffsetSource,
                &stop,
                &options,
            )?,
            None => {
                let mut src = sim::sequence(&seq);
                arm.run(
                    &mut exec,
                    model.limits(),
                    comp.as_mut(),
                    &mut src,
                    &stop,
                    &options,
                )?
            }
        }
    };

    // The log is written whatever happened.
    let live_path = live.path().to_path_buf();
    let recorded = live.finish().with_context(|| {
        format!(
            "the arm is at rest ({}), but the run's log could not be kept, so no run.csv or \
             summary.json was written (what run.live.csv holds is kept)",
            outcome.stop
        )
    })?;
    let rows = recorded.rows;
    let dropped = tap.dropped();
    // What is written from here on needs only the plan's head: the window goes.
    drop(exec);
    let plan_read = file.describe();
    let head = PlanHead::clone(plan);
    drop(file);
    let plan = &head;
    let stop_reason = outcome.stop.clone();
    let stop_from_s = outcome.braking_from_s.unwrap_or(f64::INFINITY);
    let lost_cycles = outcome.lost_cycles;
    let longest_link_gap_ms = outcome.longest_gap_s * 1e3;
    let longest_state_interval_ms = outcome.longest_state_interval_s * 1e3;
    let result = RunResult::from(outcome);
    // The measured joints against the command of the cycle before.
    let mut tracking = [0.0f64; 7];
    let (mut measured, mut measured_stopping) = (StatsAcc::default(), StatsAcc::default());
    let mut any_stopping = false;
    let mut prev: Option<([f64; 7], flexpath_core::nalgebra::Vector3<f64>)> = None;
    rows.visit(&mut |c, e| {
        if let Some((q, expected)) = &prev {
            for j in 0..7 {
                tracking[j] = tracking[j].max((c.q_measured[j] - q[j]).abs());
            }
            let p = fk_tool(&model, &c.q_measured).translation.vector;
            let err = (p - expected).norm();
            if c.t_s >= stop_from_s {
                measured_stopping.add(err);
                any_stopping = true;
            } else {
                measured.add(err);
            }
        }
        prev = Some((c.q, e.expected_m));
    })?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    write_csv_rows(&a.out.join("run.csv"), &rows)?;
    if dropped > 0 {
        eprintln!(
            "flexpath run: WARNING: {dropped} of the run's log rows were dropped (its writer was \
             not scheduled for {} s): run.csv, the figures and summary.json lack them \
             (summary.json log_rows_dropped)",
            crate::live_log::RING_ROWS as f64 * 1e-3
        );
    }
    // The full log is on disk (the writer puts every row in both files): the live one has
    // done its work.
    let _ = std::fs::remove_file(&live_path);
    let scene = crate::planning::scene_spec_for_run(plan, &a.scene)?;
    let mut run_summary = summary_of_rows(
        &model,
        plan,
        &result,
        &rows,
        comp.name(),
        &label,
        checker.as_deref(),
    )?;
    run_summary.plan = Some(flexpath_report::run::PlanFile::of(&a.plan)?);
    run_summary.plan_read = Some(plan_read);
    if force {
        run_summary.force = flexpath_report::run::force_summary_rows(
            &rows,
            force_cfg.target_n,
            force_cfg.contact_n,
            force_cfg.max_n,
        )?
        .map(|mut f| {
            f.follower = counts;
            f
        });
    }
    let summary = RobotRunSummary {
        summary: run_summary,
        robot_error: match &stop_reason {
            StopReason::Robot(e) => Some(e.clone()),
            _ => None,
        },
        robot_ip: a.robot_ip.clone(),
        robot: arm.model_name().to_string(),
        tracking_max_rad: tracking,
        measured_error: measured.stats(),
        measured_error_stopping: any_stopping.then(|| measured_stopping.stats()),
        log_rows_dropped: dropped,
        udp: udp
            .as_ref()
            .map(UdpOffsets::stats)
            .or_else(|| sensor.as_ref().map(UdpForce::stats)),
        lost_cycles,
        longest_link_gap_ms,
        longest_state_interval_ms,
        move_to_start_s: move_s,
        move_to_start_rad: move_rad,
    };
    crate::write_summary(&a.out, &summary)?;
    if a.mcap {
        let stats = crate::mcap_export::write_run_mcap(
            &a.out,
            &flexpath_report::mcap::McapSource {
                model: &model,
                plan,
                scene: scene.as_ref(),
            },
            &rows,
            &summary,
            true,
        )?;
        println!("  {}", crate::mcap_export::describe(&stats));
    }
    if !a.no_plots {
        flexpath_report::view::write_view(
            &a.out.join("view.html"),
            &format!(
                "flexpath view: {} over FCI at {}, {} compensator, {label}",
                model.name(),
                a.robot_ip,
                comp.name()
            ),
            &model,
            plan,
            scene.as_ref(),
            &flexpath_report::view::run_moments_rows(&rows)?,
        )?;
        draw_run_rows(
            &a.out,
            &model,
            &rows,
            &format!("{} on {}, {label}", comp.name(), arm.model_name()),
        )?;
        if let Some(f) = &summary.summary.force {
            flexpath_report::force::draw_force_figure(
                &a.out,
                "fig_force",
                &[flexpath_report::force::ForceRun {
                    label: "force following (measured)",
                    trace: &flexpath_report::force::ForceTrace::of_rows(&rows)?,
                }],
                f.target_used_n,
                f.ceiling_n,
                &format!("Contact force on {}: {label}", arm.model_name()),
            )?;
        }
    }
    let s = &summary.summary;
    println!(
        "run ({} on {} at {}, offsets {label}): {} (stop mode {}); {} cycles, {} over a limit",
        s.compensator,
        summary.robot,
        a.robot_ip,
        s.stop.reason,
        s.stop.mode,
        s.cycles,
        s.cycles_over_limit
    );
    println!(
        "  commanded flange: at most {:.3e} m from the offset path (time-indexed {:.3e} m); measured flange error: max {:.3e} m, RMS {:.3e} m{}",
        s.path_distance.max_m,
        s.error.max_m,
        summary.measured_error.max_m,
        summary.measured_error.rms_m,
        match &summary.measured_error_stopping {
            Some(e) => format!(
                "; while stopping max {:.3e} m, RMS {:.3e} m (at rest {:.3} s after the request)",
                e.max_m,
                e.rms_m,
                s.stop.time_to_rest_s.unwrap_or(0.0)
            ),
            None => String::new(),
        }
    );
    println!(
        "  tracking (measured vs commanded joints): max {:.2e} rad; offsets clamped {}, held {}; cycles lost by the robot link {} (longest gap {:.0} ms; longest time between states {:.1} ms)",
        tracking.iter().copied().fold(0.0, f64::max),
        s.clamps,
        s.holds,
        summary.lost_cycles,
        summary.longest_link_gap_ms,
        summary.longest_state_interval_ms
    );
    if let Some(f) = &summary.summary.force {
        println!(
            "  force (measured, tared): RMS {:.3} N from the {} N target after it was first reached, {:.2}..{:.2} N, contact lost {:.3} s, {} ceiling events",
            f.rms_error_n, force_cfg.target_n, f.min_n, f.max_n, f.contact_lost_s, f.ceiling_events
        );
    }
    if let Some(st) = &summary.udp {
        println!("  {}", describe_udp(st));
    }
    println!(
        "  {}",
        crate::simulate::wrote(
            &a.out,
            "run.csv",
            if a.no_plots {
                ""
            } else {
                "figures and view.html (3D)"
            }
        )
    );
    Ok(stop_reason == StopReason::Finished && s.cycles_over_limit == 0)
}

/// Waits for the external sensor's first sample, then averages its samples over the tare's
/// length (one a millisecond), N.
fn sensor_tare(rx: &mut UdpForce, a: &RunArgs, stop: &AtomicBool) -> Result<f64> {
    let deadline = Instant::now() + Duration::from_secs_f64(a.wait_offsets_s.max(0.0));
    while rx.newest().is_none() {
        if Instant::now() > deadline || stop.load(Ordering::Relaxed) {
            bail!(
                "no valid force sample arrived on {} within {} s (received {:?}); nothing moved",
                a.force_source,
                a.wait_offsets_s,
                rx.stats()
            );
        }
        rx.drain(0);
        std::thread::sleep(Duration::from_millis(1));
    }
    let (mut sum, mut n) = (0.0, 0u32);
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < a.force_tare_s {
        if stop.load(Ordering::Relaxed) {
            bail!("interrupted while taring the force; nothing moved");
        }
        rx.drain(0);
        if let Some(f) = rx.newest() {
            sum += f;
            n += 1;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(sum / f64::from(n.max(1)))
}

/// Asks on the terminal; anything but `yes` (or `y`) aborts.
fn confirm(question: &str) -> Result<()> {
    let stdin = std::io::stdin();
    if !stdin.is_terminal() {
        bail!("{question}\n  (no terminal to answer on: pass --yes to move without asking)");
    }
    eprint!("{question}");
    std::io::stderr().flush()?;
    let mut line = String::new();
    stdin.lock().read_line(&mut line)?;
    match line.trim() {
        "yes" | "y" => Ok(()),
        _ => bail!("not confirmed; nothing moved"),
    }
}

/// One line of a receiver's counters.
pub(crate) fn describe_udp(st: &UdpStats) -> String {
    format!(
        "udp ({}): {} received, {} accepted; dropped: {} malformed, {} bad tag, {} non-finite, \
         {} out of order (replayed or old), {} stale, {} from the future",
        if st.authenticated {
            "authenticated"
        } else {
            "no key"
        },
        st.received,
        st.accepted,
        st.malformed,
        st.bad_tag,
        st.non_finite,
        st.out_of_order,
        st.stale,
        st.future
    )
}

/// A force file for `send-offsets --force`: a CSV with header `t,f` (newtons), checked as an
/// offsets file is (rows named).
fn read_force_series(path: &std::path::Path) -> Result<Vec<(f64, Offset)>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read force file {}", path.display()))?;
    let mut lines = text.lines();
    let header = lines
        .by_ref()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))
        .unwrap_or("");
    if header.replace(' ', "") != "t,f" {
        bail!(
            "{}: the header must be `t,f` (time s, force N), got `{header}`",
            path.display()
        );
    }
    let rest: Vec<&str> = lines.collect();
    flexpath_rt::setup::parse_offsets_csv(&format!("t,y\n{}", rest.join("\n")))
        .with_context(|| path.display().to_string())
}

pub(crate) fn send_offsets(a: &SendOffsetsArgs) -> Result<()> {
    let to = parse_udp_url(&a.to).map_err(anyhow::Error::msg)?;
    let bind = if to.ip().is_loopback() {
        "127.0.0.1:0"
    } else {
        "0.0.0.0:0"
    };
    let key = a.key.as_deref().map(crate::keys::load_key).transpose()?;
    let socket = UdpSocket::bind(bind).context("cannot open a UDP socket")?;
    std::thread::sleep(Duration::from_secs_f64(a.delay_s.max(0.0)));
    // Sequence numbers from the clock in microseconds: a restarted sender continues above
    // the numbers its predecessor used, which the receiver would drop as replays.
    let mut seq = unix_now_ns() / 1000;
    let mut sent = 0u64;
    // With --force the values are forces in newtons, sent as force datagrams (an offset in
    // metres carries them through the readers below).
    let mut send = |offset: Offset| -> Result<()> {
        seq += 1;
        sent += 1;
        let bytes = match (a.force, offset) {
            (true, Offset::Metres(force_n)) => ForceDatagram {
                seq,
                sent_unix_ns: unix_now_ns(),
                force_n,
            }
            .encode(),
            (true, _) => bail!("--force sends forces: the CSV's header must be `t,f`"),
            (false, offset) => Datagram {
                seq,
                sent_unix_ns: unix_now_ns(),
                offset,
            }
            .encode(),
        };
        let sealed;
        let bytes: &[u8] = match &key {
            Some(k) => {
                sealed = k.seal(&bytes);
                &sealed
            }
            None => &bytes,
        };
        socket
            .send_to(bytes, to)
            .with_context(|| format!("cannot send to {to}"))?;
        Ok(())
    };
    let t0 = Instant::now();
    let over = |t: f64| a.duration_s.is_some_and(|d| t >= d);
    if let Some(sine) = &a.sine {
        let [amp, period] = sine[..] else {
            bail!("--sine needs AMPLITUDE_M,PERIOD_S, e.g. 0.005,4");
        };
        if !(amp.is_finite() && period.is_finite() && period > 0.0) {
            bail!("--sine needs a finite amplitude and a positive period, got {amp},{period}");
        }
        if !(a.rate_hz.is_finite() && a.rate_hz > 0.0) {
            bail!("--rate-hz must be positive");
        }
        let dt = 1.0 / a.rate_hz;
        let mut k = 0u64;
        loop {
            let t = k as f64 * dt;
            if over(t) {
                break;
            }
            // Sleep until the sample's time (no drift).
            let wait = t - t0.elapsed().as_secs_f64();
            if wait > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(wait));
            }
            send(Offset::Metres(
                amp * (2.0 * std::f64::consts::PI * t / period).sin(),
            ))?;
            k += 1;
        }
    } else if let Some(path) = &a.csv {
        let samples = if a.force {
            read_force_series(path)?
        } else {
            crate::simulate::read_offset_series(path)?
        };
        for (t, off) in samples {
            if over(t) {
                break;
            }
            let wait = t - t0.elapsed().as_secs_f64();
            if wait > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(wait));
            }
            send(off)?;
        }
    } else if a.stdin {
        for (n, line) in std::io::stdin().lock().lines().enumerate() {
            let line = line?;
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let y: f64 = line
                .parse()
                .with_context(|| format!("stdin line {}: `{line}` is not a number", n + 1))?;
            send(Offset::Metres(y))?;
            if over(t0.elapsed().as_secs_f64()) {
                break;
            }
        }
    } else {
        bail!("say what to send: --sine AMPLITUDE_M,PERIOD_S, --csv FILE or --stdin");
    }
    eprintln!(
        "flexpath send-offsets: sent {sent} {}{}datagrams to {to} in {:.1} s",
        if key.is_some() { "authenticated " } else { "" },
        if a.force { "force " } else { "" },
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn realtime_errors_name_the_flag() {
        let e = anyhow::anyhow!("libfranka: Running kernel does not have realtime capabilities.");
        let msg = format!("{:#}", super::with_realtime_hint(e, false));
        assert!(
            msg.contains("--no-realtime") && msg.contains("Running kernel"),
            "{msg}"
        );
        let e = anyhow::anyhow!("connection refused");
        assert!(!format!("{:#}", super::with_realtime_hint(e, false)).contains("--no-realtime"));
        let e = anyhow::anyhow!("libfranka: unable to set realtime scheduling: EPERM");
        assert!(!format!("{:#}", super::with_realtime_hint(e, true)).contains("--no-realtime"));
    }
}
