//! End to end on loopback: `flexpath run` drives franka-sim (an FR3 in MuJoCo speaking FCI
//! v10) with offsets streamed over UDP by `flexpath send-offsets`; then a second run is
//! interrupted with SIGINT and must stop cleanly and still write its log.
//!
//! Needs `FLEXPATH_FRANKA_SIM=DIR` with `DIR/venv/bin/python` (franka-sim 1.1.7) and
//! `DIR/fr3.xml`, as `scripts/franka_sim/setup.sh DIR` makes them; `.ci/run` does. Without it
//! the test says so loudly and passes, unless `FLEXPATH_REQUIRE_FRANKA_SIM=1`.
#![allow(clippy::unwrap_used, missing_docs)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

fn flexpath() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flexpath"))
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// One franka-sim test at a time, from its planning to its last simulator's end: every
/// simulator listens on FCI's port 1337 of loopback, the tests of this file run on parallel
/// threads, and a plan computed beside a run (two cores) slows the simulator's physics below
/// real time, which the force test feels as lost contact.
static FCI_PORT: Mutex<()> = Mutex::new(());

/// The turn of one test ([`FCI_PORT`]); a test that failed while holding it has killed its
/// simulator all the same.
fn take_turn() -> MutexGuard<'static, ()> {
    FCI_PORT
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The simulator process (killed by its process id when dropped), the motion-limit
/// violations its own checker reported on stderr, and the slowest real-time factor it reported
/// (franka-sim warns, per 5 s of wall time, when its physics runs below 0.95x real time).
struct Sim {
    child: Child,
    violations: Arc<Mutex<Vec<String>>>,
    slowest_rtf: Arc<Mutex<f64>>,
}

impl Sim {
    /// The slowest real-time factor the simulator reported so far (1 if it never warned).
    fn slowest_rtf(&self) -> f64 {
        *self.slowest_rtf.lock().unwrap()
    }
}

/// `simulation running at 0.58x real time (physics overloaded)` -> 0.58.
fn rtf_of(line: &str) -> Option<f64> {
    line.split("simulation running at ")
        .nth(1)?
        .split('x')
        .next()?
        .parse()
        .ok()
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_sim(dir: &Path) -> Sim {
    start_sim_with(dir, &[])
}

/// franka-sim with `args` for `serve.py` (for example a virtual tissue).
fn start_sim_with(dir: &Path, args: &[&str]) -> Sim {
    let mut child = Command::new(dir.join("venv/bin/python"))
        .arg(repo_root().join("scripts/franka_sim/serve.py"))
        .args(args)
        .env("FR3_MJCF", dir.join("fr3.xml"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start franka-sim");
    let stdout = child.stdout.take().unwrap();
    let stderr = child.stderr.take().unwrap();
    let violations = Arc::new(Mutex::new(Vec::new()));
    let found = Arc::clone(&violations);
    let slowest_rtf = Arc::new(Mutex::new(1.0_f64));
    let slowest = Arc::clone(&slowest_rtf);
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("franka-sim: {line}");
            if line.contains("limit violated") {
                found.lock().unwrap().push(line);
            } else if let Some(rtf) = rtf_of(&line) {
                let mut s = slowest.lock().unwrap();
                *s = s.min(rtf);
            }
        }
    });
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if line.contains("flexpath-sim-ready") {
                let _ = tx.send(());
            }
        }
    });
    let sim = Sim {
        child,
        violations,
        slowest_rtf,
    };
    rx.recv_timeout(Duration::from_secs(60))
        .expect("franka-sim did not start within 60 s");
    sim
}

/// Waits for a child with a deadline; kills it if it overruns.
fn wait_bounded(child: &mut Child, limit: Duration, what: &str) -> std::process::ExitStatus {
    let t = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if t.elapsed() > limit {
            let _ = child.kill();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// Prints what a person reads first about a run (the test's log is where these numbers are
/// reported).
fn report(what: &str, s: &serde_json::Value) {
    let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "{what}: commands at most {:.2e} m from the offset path (stopping: {:.2e} m); measured \
         flange error max {:.2e} m, RMS {:.2e} m; while stopping max {:.2e} m, RMS {:.2e} m; \
         p99 qdd/limit {:.3}, qddd/limit {:.3}; lost cycles {}",
        f(&s["path_distance"]["max_m"]),
        f(&s["stop"]["max_path_distance_m"]),
        f(&s["measured_error"]["max_m"]),
        f(&s["measured_error"]["rms_m"]),
        f(&s["measured_error_stopping"]["max_m"]),
        f(&s["measured_error_stopping"]["rms_m"]),
        f(&s["smoothness"]["qdd_p99"]),
        f(&s["smoothness"]["qddd_p99"]),
        s["lost_cycles"]
    );
}

fn max_of(v: &serde_json::Value) -> f64 {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .fold(0.0, f64::max)
}

/// Starts `flexpath run PLAN` on the simulator with `extra` options; the receiver gets a
/// message when the plan (not the move to its start) begins.
fn spawn_run(plan: &Path, extra: &[&str], out: &Path) -> (Child, mpsc::Receiver<()>) {
    let mut run = flexpath()
        .arg("run")
        .arg(plan)
        .args(["--robot-ip", "127.0.0.1", "--yes", "--no-realtime"])
        .args(extra)
        .arg("--out")
        .arg(out)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = run.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{line}");
            if line.contains("Ctrl-C stops") {
                let _ = tx.send(());
            }
        }
    });
    (run, rx)
}

/// franka-sim's own checker (its differencing of the stream as received, against the FR3's
/// limits; not enforced, so that a report does not abort the run) checks flexpath's command
/// streams with code nobody here wrote. For a run in which the robot link lost no cycle, no
/// position, velocity or acceleration report is allowed, and at most five jerk steps below
/// twice the limit (seen when the machine is busy and the simulator's and the client's cycle
/// timing disagree; an idle machine shows none). A run with lost cycles (the robot then
/// extrapolates, as a real one does, and a late command may differ from the extrapolation) is
/// only reported, not failed: that is the machine's real-time behaviour, not flexpath's.
fn check_sim_reports(sim: &Sim, seen: &mut usize, summary: &serde_json::Value, run: &str) {
    // The run's log is whole: the loop's ring to its writer never overflowed.
    assert_eq!(
        summary["log_rows_dropped"], 0,
        "{run}: rows of the run's log were dropped"
    );
    // Give the simulator's stderr a moment to arrive.
    std::thread::sleep(Duration::from_millis(300));
    let all = sim.violations.lock().unwrap().clone();
    let new = &all[*seen..];
    *seen = all.len();
    if new.is_empty() {
        return;
    }
    let lost = summary["lost_cycles"].as_u64().unwrap();
    eprintln!("note: franka-sim reported during {run} ({lost} cycles lost): {new:#?}");
    if lost == 0 {
        let jerk_only = new.iter().all(|l| {
            l.contains("acceleration_discontinuity") && jerk_ratio(l).is_some_and(|r| r < 2.0)
        });
        assert!(
            jerk_only && new.len() <= 5,
            "franka-sim reported during {run}: {new:#?}"
        );
    }
}

/// `... = 7305.77 rad/s^3, limit 5000 rad/s^3 ...` -> 1.46.
fn jerk_ratio(line: &str) -> Option<f64> {
    let value: f64 = line
        .split(" = ")
        .nth(1)?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    let limit: f64 = line
        .rsplit(", limit ")
        .next()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    Some(value.abs() / limit)
}

#[test]
fn flexpath_run_drives_franka_sim_with_live_offsets() {
    let Some(dir) = std::env::var_os("FLEXPATH_FRANKA_SIM").map(PathBuf::from) else {
        assert!(
            std::env::var_os("FLEXPATH_REQUIRE_FRANKA_SIM").is_none(),
            "FLEXPATH_REQUIRE_FRANKA_SIM is set but FLEXPATH_FRANKA_SIM is not"
        );
        eprintln!(
            "\n*** SKIPPED: the franka-sim end-to-end test needs FLEXPATH_FRANKA_SIM=DIR \
             (scripts/franka_sim/setup.sh DIR) ***\n"
        );
        return;
    };
    let _turn = take_turn();
    let tmp = std::env::temp_dir().join(format!("flexpath-franka-sim-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();

    // The paper circle planned for the FR3 (its own limits, position-dependent velocity
    // limits included): it plans at full size, no shrinking needed.
    let plan = tmp.join("fr3.flexplan");
    let out = flexpath()
        .args(["plan", "--robot", "fr3", "--out"])
        .arg(&plan)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let sim = start_sim(&dir);

    // 1. A whole run with breathing offsets (+-5 mm at 0.25 Hz) streamed over UDP.
    let port = 47_000 + (std::process::id() % 1000) as u16;
    let url = format!("udp://127.0.0.1:{port}");
    let mut sender = flexpath()
        .args([
            "send-offsets",
            &url,
            "--sine",
            "0.005,4",
            // Longer than any run (the sender is killed when the run ends): on a machine where
            // the simulator runs at half real time, the move to the start and the 10 s path
            // took the 40 s this once was (CI, 2026-12-21: "offsets stopped arriving").
            "--duration-s",
            "600",
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let run1 = tmp.join("run1");
    let mut seen = 0;
    let (mut run, _started) = spawn_run(&plan, &["--offsets", &url, "--mcap"], &run1);
    let status = wait_bounded(&mut run, Duration::from_secs(120), "flexpath run");
    let _ = sender.kill();
    let _ = sender.wait();
    assert!(status.success(), "flexpath run failed: {status}");
    let s = summary(&run1);
    check_sim_reports(&sim, &mut seen, &s, "run 1");
    assert_eq!(s["finished"], true, "{s:#}");
    assert_eq!(s["cycles_over_limit"], 0, "{s:#}");
    assert_eq!(
        s["stop"]["reason"], "finished the path and came to rest",
        "{s:#}"
    );
    assert_eq!(s["stop"]["mode"], "end");
    report("run 1 (breathing over UDP, to the end)", &s);
    assert!(
        s["udp"]["accepted"].as_u64().unwrap() > 1000,
        "{:#}",
        s["udp"]
    );
    // The path is 10 s long: at least that many 1 ms cycles ran.
    assert!(s["cycles"].as_u64().unwrap() >= 10_000, "{s:#}");
    // The simulated arm's measured joints track the commands: its joint controller lags by a
    // few milliradians at the path's speed (measured 5e-3 rad on an idle machine; up to 2e-2 rad
    // when the machine is busy and the simulator falls behind, losing cycles).
    let tracking = max_of(&s["tracking_max_rad"]);
    assert!(tracking < 3e-2, "tracking {tracking} rad");
    // The run's 3D view is written beside its log (the browser checks of the view are in
    // tests/view.rs).
    assert!(std::fs::metadata(run1.join("view.html")).unwrap().len() > 500_000);
    // Every libfranka rule held on the command stream (checked again from the CSV).
    let csv = std::fs::read_to_string(run1.join("run.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let viol = header.iter().position(|h| *h == "violation").unwrap();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (dist, rate, offset) = (col("path_distance"), col("rate"), col("offset_m"));
    let mut rows = 0;
    // The largest distance from the offset path at path rate 1, with the time and the
    // requested offset where it was.
    let mut on_path = (0.0f64, 0.0f64, 0.0f64);
    let mut ramp_done_s: Option<f64> = None;
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), header.len(), "ragged CSV row");
        assert_eq!(f[viol], "0", "{l}");
        rows += 1;
        // The live offset is wherever the sensor is when the run starts (not the plan's 0): the
        // arm catches up with it while the path rate ramps up from rest, and where that asks
        // for more acceleration than the arm has, the compensator lags by millimetres for a
        // moment. While the rate ramps down to rest, the offset curve ends on the last point's
        // grid offset, and the compensator arrives there late by up to a millimetre (measured
        // 1.0-1.3e-3 m in the last 0.15 s). How much of either shows depends on the sine's
        // phase at the ramps (CI, 2026-12-23: 1.0e-3 m). At path rate 1 (from 0.1 s after the
        // start ramp), the commands stay on the offset path.
        let t: f64 = f[0].parse().unwrap();
        let steady = f[rate].parse::<f64>().unwrap() >= 0.999;
        if ramp_done_s.is_none() && steady {
            ramp_done_s = Some(t);
        }
        let d: f64 = f[dist].parse().unwrap();
        if steady && ramp_done_s.is_some_and(|r| t > r + 0.1) && d > on_path.0 {
            on_path = (d, t, f[offset].parse().unwrap());
        }
    }
    let ramp_done_s = ramp_done_s.expect("the path rate never reached 1");
    assert_eq!(rows, s["cycles"].as_u64().unwrap());
    // `--mcap`: the commanded and the measured joints, one message each per cycle.
    let bytes = std::fs::read(run1.join("run.mcap")).unwrap();
    let (mut commanded, mut measured) = (0u64, 0u64);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        match m.unwrap().channel.topic.as_str() {
            "/joint_states" => commanded += 1,
            "/joint_states/measured" => measured += 1,
            _ => {}
        }
    }
    assert_eq!((commanded, measured), (rows, rows));
    let (worst_m, worst_t, worst_offset_m) = on_path;
    eprintln!(
        "run 1: at path rate 1 (from 0.1 s after the start ramp, over at {ramp_done_s:.3} s), \
         commands at most {worst_m:.2e} m from the offset path (at {worst_t:.3} s, offset \
         {worst_offset_m:.4} m)"
    );
    assert!(
        worst_m < 5e-4,
        "commands {worst_m} m from the offset path at {worst_t} s (offset {worst_offset_m} m; \
         the start ramp was over at {ramp_done_s} s)"
    );

    // 2. Ctrl-C in the middle of a run: braked to rest, log written.
    let run2 = tmp.join("run2");
    let (mut run, rx) = spawn_run(&plan, &["--offsets", "sine"], &run2);
    rx.recv_timeout(Duration::from_secs(60))
        .expect("the second run did not start");
    std::thread::sleep(Duration::from_secs(3));
    let kill = Command::new("kill")
        .args(["-INT", &run.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = wait_bounded(
        &mut run,
        Duration::from_secs(30),
        "interrupted flexpath run",
    );
    assert_eq!(status.code(), Some(1), "an interrupted run exits with 1");
    let s = summary(&run2);
    check_sim_reports(&sim, &mut seen, &s, "run 2");
    assert_eq!(s["finished"], false);
    assert_eq!(s["cycles_over_limit"], 0, "{s:#}");
    assert_eq!(
        s["stop"]["reason"], "stop requested (Ctrl-C): came to rest",
        "{s:#}"
    );
    // Along the path, not joint by joint.
    assert_eq!(s["stop"]["mode"], "path", "{s:#}");
    report("run 2 (Ctrl-C after 3 s)", &s);
    let requested = s["stop"]["requested_at_s"].as_f64().unwrap();
    let to_rest = s["stop"]["time_to_rest_s"].as_f64().unwrap();
    // Run time is the simulator's, which runs slower than the wall clock (0.86-0.92x on two
    // cores, less when the machine is busy).
    assert!(requested > 0.5 && requested < 6.0, "{requested}");
    assert!(to_rest < 1.5, "the stop took {to_rest} s");
    let stopping = s["stop"]["max_path_distance_m"].as_f64().unwrap();
    assert!(stopping < 5e-4, "{stopping} m from the path while stopping");

    // 3. The offset stream dies 3 s into a run: braked to rest after the timeout.
    let url3 = format!("udp://127.0.0.1:{}", port + 1);
    let run3 = tmp.join("run3");
    let (mut run, rx) = spawn_run(
        &plan,
        &["--offsets", &url3, "--offset-timeout-ms", "50"],
        &run3,
    );
    // The test is the sensor: a datagram every 5 ms until 3 s after the run began.
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let target = format!("127.0.0.1:{}", port + 1);
    let t0 = Instant::now();
    let mut started: Option<Instant> = None;
    let mut seq = 0u64;
    loop {
        if started.is_none() && rx.try_recv().is_ok() {
            started = Some(Instant::now());
        }
        if started.is_some_and(|t| t.elapsed() > Duration::from_secs(3)) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "the third run did not start"
        );
        seq += 1;
        let d = flexpath_rt::udp::Datagram {
            seq,
            sent_unix_ns: flexpath_rt::udp::unix_now_ns(),
            offset: flexpath_rt::executor::Offset::Metres(0.002),
        };
        sock.send_to(&d.encode(), &target).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = wait_bounded(
        &mut run,
        Duration::from_secs(30),
        "flexpath run with lost offsets",
    );
    assert_eq!(status.code(), Some(1));
    let s = summary(&run3);
    check_sim_reports(&sim, &mut seen, &s, "run 3");
    assert_eq!(s["cycles_over_limit"], 0, "{s:#}");
    assert!(
        s["stop"]["reason"]
            .as_str()
            .unwrap()
            .starts_with("offsets stopped arriving"),
        "{}",
        s["stop"]
    );
    assert_eq!(s["stop"]["mode"], "path", "{s:#}");
    report("run 3 (offsets lost after 3 s)", &s);
    let requested = s["stop"]["requested_at_s"].as_f64().unwrap();
    assert!(requested > 0.5 && requested < 4.0, "{requested}");
    let stopping = s["stop"]["max_path_distance_m"].as_f64().unwrap();
    assert!(stopping < 5e-4, "{stopping} m from the path while stopping");
    assert!(
        s["udp"]["accepted"].as_u64().unwrap() > 100,
        "{:#}",
        s["udp"]
    );

    // 4. A plan made for the Panda is refused by the FR3, before anything moves.
    let panda = tmp.join("panda.flexplan");
    let out = flexpath()
        .args([
            "plan",
            "--robot",
            "panda",
            "--dt",
            "0.02",
            "--q7-samples",
            "240",
            "--out",
        ])
        .arg(&panda)
        .output()
        .unwrap();
    assert!(out.status.success());
    let out = flexpath()
        .arg("run")
        .arg(&panda)
        .args(["--robot-ip", "127.0.0.1", "--yes", "--no-realtime"])
        .arg("--out")
        .arg(tmp.join("run4"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("made for robot `panda`") && err.contains("`fr3`"),
        "{err}"
    );
    assert!(!tmp.join("run4").exists(), "nothing should have run");

    let _ = std::fs::remove_dir_all(&tmp);
}

/// Force following on franka-sim: a virtual tissue (Kelvin-Voigt, 1000 N/m, 10 N s/m) under the
/// paper circle, its skin breathing +-10 mm at 0.25 Hz, pushes on the probe tip inside the
/// simulator's physics (`scripts/franka_sim/tissue.py`) and is published as O_F_ext_hat_K with
/// a bias; `flexpath run --offsets force` tares it in free air, moves to the start and holds
/// 5 N over the whole path.
#[test]
fn flexpath_run_holds_a_contact_force_on_franka_sim_tissue() {
    let Some(dir) = std::env::var_os("FLEXPATH_FRANKA_SIM").map(PathBuf::from) else {
        assert!(
            std::env::var_os("FLEXPATH_REQUIRE_FRANKA_SIM").is_none(),
            "FLEXPATH_REQUIRE_FRANKA_SIM is set but FLEXPATH_FRANKA_SIM is not"
        );
        eprintln!(
            "\n*** SKIPPED: the franka-sim force test needs FLEXPATH_FRANKA_SIM=DIR \
             (scripts/franka_sim/setup.sh DIR) ***\n"
        );
        return;
    };
    let _turn = take_turn();
    let tmp = std::env::temp_dir().join(format!("flexpath-franka-force-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let plan = tmp.join("fr3.fxp");
    let out = flexpath()
        .args(["plan", "--robot", "fr3", "--out"])
        .arg(&plan)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The still skin is the plane of the circle (z = 0.1 m, the probe pointing down, -z);
    // the flange is the probe tip, 0.107 m beyond the link7 frame. A run that misses what
    // [`steady_force_verdict`] holds it to is reported and repeated once (see
    // [`force_run_twice`]): what is checked is flexpath's loop on a simulator that keeps
    // up, not the machine's scheduling.
    let run_dir = tmp.join("force");
    let (sim, s) = force_run_twice(&dir, &plan, &[], &[], &run_dir, true, "over FCI");
    let f = &s["force"];
    eprintln!("force on franka-sim: {f:#}");
    assert_eq!(f["source"], "measured");
    // The force published by the simulator's tissue, tared, over the steady part (path rate 1):
    // see [`steady_force_verdict`] for what is asserted when the simulator keeps up and when it
    // does not. Over the whole run after the force first reached the target (the start, where
    // the probe arrives on a breathing skin while the path rate ramps up, and the end ramp
    // included): out of contact for under 0.5 s, never near the ceiling; its RMS is reported,
    // not bounded by the goal (see BENCHMARKS.md).
    let st = &f["steady"];
    let num = |v: &serde_json::Value| v.as_f64().unwrap();
    eprintln!(
        "franka-sim force: steady RMS {:.3} N, {:.2}..{:.2} N; whole run RMS {:.3} N, \
         {:.2}..{:.2} N; simulator at {:.2}x real time or faster, {} cycles lost",
        num(&st["rms_error_n"]),
        num(&st["min_n"]),
        num(&st["max_n"]),
        num(&f["rms_error_n"]),
        num(&f["min_n"]),
        num(&f["max_n"]),
        sim.slowest_rtf(),
        s["lost_cycles"]
    );
    if let Err(e) = steady_force_verdict(st, kept_up(&sim, &s), true) {
        panic!("over FCI, both runs: {e}");
    }
    // Never out of contact at path rate 1. Over the whole run, the start depends on where
    // the breathing skin is when the move to the start ends: pressing already (7-9 N), or
    // above it, when the first contact and a brief loss while the path rate ramps up can
    // follow (0.19 s once in CI); bounded here, reported in BENCHMARKS.md.
    assert_eq!(num(&st["contact_lost_s"]), 0.0, "{st:#}");
    assert!(num(&f["contact_lost_s"]) < 0.5, "{f:#}");
    assert!(num(&f["max_n"]) < 15.0, "{f:#}");
    // The tare, taken in free air before the move to the start, is the simulator's bias.
    let tare: Vec<f64> = f["follower"]["tare_n"]
        .as_array()
        .unwrap()
        .iter()
        .map(num)
        .collect();
    for (t, b) in tare.iter().zip([1.40, -0.37, 1.72]) {
        assert!((t - b).abs() < 0.05, "tare {tare:?}");
    }
    assert!(run_dir.join("fig_force.png").exists());
    drop(sim);

    // The same with an external force sensor: the simulator's tissue also sends its normal
    // force (plus a 0.8 N sensor offset) as force datagrams, and `run --force-source udp://`
    // follows those instead of FCI's estimate. (A new simulator: the tare needs the probe in
    // free air, where the arm starts.)
    let port = 46_000 + (std::process::id() % 1000) as u16;
    let port_s = port.to_string();
    let run_dir = tmp.join("force-udp");
    let url = format!("udp://127.0.0.1:{port}");
    let (sim, s) = force_run_twice(
        &dir,
        &plan,
        &["--udp-force", &port_s],
        &["--force-source", &url],
        &run_dir,
        false,
        "over UDP",
    );
    let f = &s["force"];
    let st = &f["steady"];
    eprintln!(
        "franka-sim force over UDP: steady RMS {:.3} N, {:.2}..{:.2} N; tare {:.2} N; udp {}; \
         simulator at {:.2}x real time or faster, {} cycles lost",
        num(&st["rms_error_n"]),
        num(&st["min_n"]),
        num(&st["max_n"]),
        num(&f["follower"]["tare_normal_n"]),
        s["udp"],
        sim.slowest_rtf(),
        s["lost_cycles"]
    );
    // As over FCI above, but not held to the goal (see [`steady_force_verdict`]): from the
    // external sensor the samples also wait in a socket between two processes (4.65..5.34 N
    // on an idle machine, down to 3.87 N when the machine was busy with a build, 2.72 N in CI).
    if let Err(e) = steady_force_verdict(st, kept_up(&sim, &s), false) {
        panic!("over UDP, both runs: {e}");
    }
    assert!(
        (num(&f["follower"]["tare_normal_n"]) - 0.8).abs() < 0.05,
        "{f:#}"
    );
    assert!(
        s["udp"]["accepted"].as_u64().unwrap() > 5000,
        "{:#}",
        s["udp"]
    );
    let _ = std::fs::remove_dir_all(&tmp);
}

/// Faults on the robot link, injected by the simulator's launcher into its own UDP socket
/// (`scripts/franka_sim/serve.py --state-loss ...`): scattered losses, jitter, duplicates and
/// reordering of the states, and lost, late, reordered and duplicated commands are ridden
/// through; a 100 ms stall of the state
/// stream and 30 states lost in a row stop the run along the path, within the limits, and
/// the log says so.
#[test]
fn flexpath_run_rides_through_or_stops_on_faults_of_the_robot_link() {
    let Some(dir) = std::env::var_os("FLEXPATH_FRANKA_SIM").map(PathBuf::from) else {
        assert!(
            std::env::var_os("FLEXPATH_REQUIRE_FRANKA_SIM").is_none(),
            "FLEXPATH_REQUIRE_FRANKA_SIM is set but FLEXPATH_FRANKA_SIM is not"
        );
        eprintln!("\n*** SKIPPED: the franka-sim fault test needs FLEXPATH_FRANKA_SIM=DIR ***\n");
        return;
    };
    let _turn = take_turn();
    let tmp = std::env::temp_dir().join(format!("flexpath-franka-faults-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let plan = tmp.join("fr3.fxp");
    let out = flexpath()
        .args(["plan", "--robot", "fr3", "--out"])
        .arg(&plan)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The one-off faults come 3 s after the plan's motion began (the session's second Move
    // command; the first is the move to the start): about 1 s into the path here.
    // What happens: rides through, or a stop along the path with the gap measured by the
    // robot's count (states lost) or by the clock (a stall; franka-sim's count goes on by one).
    let cases: [(&str, &[&str], Option<&str>); 3] = [
        (
            "1 % state loss, 5 ms jitter, 1 % duplicates; 1 % command loss, commands delayed \
             0..3 ms (reordered), 1 % duplicated",
            &[
                "--state-loss",
                "0.01",
                "--state-jitter-ms",
                "5",
                "--state-duplicate",
                "0.01",
                "--command-loss",
                "0.01",
                "--command-jitter-ms",
                "3",
                "--command-duplicate",
                "0.01",
            ],
            None,
        ),
        (
            "a 100 ms stall",
            &["--stall-at", "3", "--stall-ms", "100"],
            Some("longest_state_interval_ms"),
        ),
        (
            "30 states lost in a row",
            &["--burst-loss-at", "3", "--burst-loss", "30"],
            Some("longest_link_gap_ms"),
        ),
    ];
    for (n, (what, faults, stops_on)) in cases.into_iter().enumerate() {
        let sim = start_sim_with(&dir, faults);
        let run_dir = tmp.join(format!("fault{n}"));
        let (mut run, _started) = spawn_run(&plan, &["--offsets", "sine"], &run_dir);
        let status = wait_bounded(&mut run, Duration::from_secs(120), "flexpath run (faults)");
        let s = summary(&run_dir);
        let mut seen = 0;
        check_sim_reports(&sim, &mut seen, &s, what);
        report(what, &s);
        eprintln!(
            "{what}: stop {}; lost cycles {}, longest gap {} ms by the count, {} ms by the clock",
            s["stop"]["reason"],
            s["lost_cycles"],
            s["longest_link_gap_ms"],
            s["longest_state_interval_ms"]
        );
        // Within every limit whatever happened, and the log complete: one CSV row per cycle.
        assert_eq!(s["cycles_over_limit"], 0, "{what}: {s:#}");
        let rows = std::fs::read_to_string(run_dir.join("run.csv"))
            .unwrap()
            .lines()
            .count();
        assert_eq!(rows as u64, s["cycles"].as_u64().unwrap() + 1, "{what}");
        // The log kept as the run went is removed once the full one is written.
        assert!(!run_dir.join("run.live.csv").exists(), "{what}");
        let Some(gap) = stops_on else {
            assert!(status.success(), "{what}: {status}: {s:#}");
            assert_eq!(s["finished"], true, "{what}: {s:#}");
            assert!(
                s["lost_cycles"].as_u64().unwrap() > 0,
                "{what}: no loss seen: {s:#}"
            );
            continue;
        };
        assert_eq!(status.code(), Some(1), "{what}: {s:#}");
        assert_eq!(s["finished"], false, "{what}: {s:#}");
        assert_eq!(s["stop"]["mode"], "path", "{what}: {s:#}");
        let reason = s["stop"]["reason"].as_str().unwrap();
        assert!(reason.contains("robot link was silent"), "{what}: {reason}");
        let limit = if gap == "longest_link_gap_ms" {
            20.0
        } else {
            75.0
        };
        assert!(s[gap].as_f64().unwrap() > limit, "{what}: {s:#}");
        // Came to rest along the path: the commands stayed near the offset path while
        // stopping.
        assert!(
            s["stop"]["max_path_distance_m"].as_f64().unwrap() < 5e-3,
            "{what}: {s:#}"
        );
        drop(sim);
    }

    // A run killed (SIGKILL) 3 s into the path leaves its log up to its last cycles in
    // run.live.csv, every row whole.
    let sim = start_sim(&dir);
    let run_dir = tmp.join("killed");
    let (mut run, started) = spawn_run(&plan, &["--offsets", "sine"], &run_dir);
    started
        .recv_timeout(Duration::from_secs(90))
        .expect("the run did not start");
    std::thread::sleep(Duration::from_secs(3));
    run.kill().unwrap();
    let _ = run.wait();
    let live = std::fs::read_to_string(run_dir.join("run.live.csv")).unwrap();
    let mut lines = live.lines();
    let columns = lines.next().unwrap().split(',').count();
    let mut last_t = 0.0f64;
    let mut rows = 0;
    for line in lines {
        let values: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        assert_eq!(values.len(), columns, "{line}");
        assert!(values[0] > last_t, "{line}");
        last_t = values[0];
        rows += 1;
    }
    eprintln!("killed run: run.live.csv has {rows} rows, up to {last_t} s");
    // (3 s of wall time; the simulator runs below real time, so fewer cycles: 1.9 s here.)
    assert!(
        rows >= 1000 && last_t >= 1.0,
        "{rows} rows up to {last_t} s"
    );
    assert!(!run_dir.join("run.csv").exists());
    drop(sim);
    std::fs::remove_dir_all(&tmp).unwrap();
}

/// The simulator kept up with real time during a run: it never warned of a real-time factor
/// below 0.95 and the robot link lost at most 50 cycles.
fn kept_up(sim: &Sim, summary: &serde_json::Value) -> bool {
    sim.slowest_rtf() >= 0.95 && summary["lost_cycles"].as_u64().unwrap() <= 50
}

/// The force over the steady part of a force-following run (path rate 1), against the goal:
/// an RMS of at most 0.5 N from the 5 N target. A simulator that keeps up ([`kept_up`]) shows
/// it (4.55..5.44 N, RMS 0.13-0.17 N; BENCHMARKS.md has the figures) and is held to it, and to
/// 3.5..6.5 N (franka-sim's warning averages 5 s, so a run without one can still hide a slower
/// second: 4.26..6.19 N, RMS 0.27 N, at 0.91x with one cycle lost). On this 2-core machine franka-sim's physics often runs at 0.55-0.93x real
/// time even when nothing else runs (the robot's clock then lags the wall clock, and cycles are
/// lost); the force then strays further (RMS 0.27-0.69 N, down to 1.7 N; in CI on
/// 2026-12-21, at 0.53-0.78x, one run reached 1.35..13.58 N, RMS 1.93 N, with 43 cycles lost,
/// and its repetition 1.71..5.89 N, RMS 0.69 N). What is asserted then is what the loop must
/// hold whatever the simulator does: the contact (never below the 1 N contact force, never
/// lost) and the ceiling (below 15 N); the RMS is reported.
///
/// `goal`: whether the goal applies at all. It does over FCI; from the external sensor over
/// UDP the force also waits in a socket between the simulator's thread and flexpath, which
/// the simulator's real-time warnings do not see (2.72..5.47 N, RMS 0.42 N, in CI with the
/// simulator at 1.00x and no cycle lost; 4.65..5.34 N on an idle machine): there a simulator
/// that kept up is held to the bounds this run always had, an RMS of at most 1 N within
/// 2..8 N.
///
/// `Err` says what was missed.
fn steady_force_verdict(st: &serde_json::Value, kept_up: bool, goal: bool) -> Result<(), String> {
    let num = |k: &str| st[k].as_f64().unwrap();
    let (rms, lo, hi) = (num("rms_error_n"), num("min_n"), num("max_n"));
    let ok = num("duration_s") > 8.0
        && num("contact_lost_s") == 0.0
        && match (kept_up, goal) {
            (true, false) => rms <= 1.0 && lo >= 2.0 && hi <= 8.0,
            (true, true) => rms <= 0.5 && lo >= 3.5 && hi <= 6.5,
            (false, _) => lo >= 1.0 && hi < 15.0,
        };
    let held_to = match (kept_up, goal) {
        (true, false) => "the simulator keeping up: RMS <= 1 N within 2..8 N",
        (true, true) => "the simulator keeping up: RMS <= 0.5 N within 3.5..6.5 N",
        (false, _) => "the simulator behind real time: contact kept, 1..15 N",
    };
    if ok {
        Ok(())
    } else {
        Err(format!(
            "{held_to}, missed: steady RMS {rms:.3} N, {lo:.2}..{hi:.2} N, over {:.2} s, \
             contact lost {:.3} s",
            num("duration_s"),
            num("contact_lost_s")
        ))
    }
}

/// One force-following run on a new simulator over the breathing tissue of the force test
/// (`sim_args` added to the simulator's, `run_args` to `flexpath run --offsets force`),
/// repeated once if it misses what [`steady_force_verdict`] holds it to (a run with the
/// simulator behind real time from one second to the next can do so without a warning: in
/// CI on 2026-12-22 at 1.00x with 2 cycles lost, RMS 0.395 N but down to 2.38 N), or that
/// came to rest at the force ceiling with the simulator behind real time. What holds whatever
/// the simulator does is asserted on every attempt: no cycle over a limit; and the run
/// succeeds and finishes unless it stopped at the ceiling on a simulator behind real time
/// (then the second attempt must succeed). Returns the kept attempt's simulator and summary.
fn force_run_twice(
    dir: &Path,
    plan: &Path,
    sim_args: &[&str],
    run_args: &[&str],
    run_dir: &Path,
    goal: bool,
    what: &str,
) -> (Sim, serde_json::Value) {
    for attempt in 1..=2 {
        let mut args = vec![
            "--tissue",
            "k=1000,b=10",
            "--surface",
            "sine:0.01,4",
            "--plane",
            "0.6,0,0.1,0,0,-1",
            "--tip-z",
            "0.107",
        ];
        args.extend_from_slice(sim_args);
        let sim = start_sim_with(dir, &args);
        let mut all_args = vec!["--offsets", "force"];
        all_args.extend_from_slice(run_args);
        let (mut run, _started) = spawn_run(plan, &all_args, run_dir);
        let status = wait_bounded(
            &mut run,
            Duration::from_secs(150),
            "flexpath run --offsets force",
        );
        let s = summary(run_dir);
        check_sim_reports(&sim, &mut 0, &s, what);
        assert_eq!(s["cycles_over_limit"], 0, "{s:#}");
        let kept = kept_up(&sim, &s);
        // A run that came to rest along the path because the force stayed above the ceiling
        // is a safe stop, not a wrong command; with the simulator behind real time (the loop
        // then sees the tissue later than the arm presses it; CI rehearsal of 2026-12-23 at
        // 0.80-0.89x: 15.8 N, stopped, steady RMS 0.287 N) it is repeated once like a miss.
        let stopped_at_ceiling = !status.success()
            && s["stop"]["reason"]
                .as_str()
                .is_some_and(|r| r.contains("above the ceiling"));
        let verdict = if stopped_at_ceiling && !kept {
            Err(format!(
                "stopped along the path: {}",
                s["stop"]["reason"].as_str().unwrap_or("")
            ))
        } else {
            assert!(status.success(), "flexpath run failed: {status}: {s:#}");
            assert_eq!(s["finished"], true, "{s:#}");
            steady_force_verdict(&s["force"]["steady"], kept, goal)
        };
        match verdict {
            Err(e) if attempt == 1 => eprintln!(
                "note: the force run {what} missed ({e}; simulator at {:.2}x or faster, {} \
                 cycles lost); repeating it once",
                sim.slowest_rtf(),
                s["lost_cycles"]
            ),
            Err(e) if !status.success() => panic!("{what}, both runs: {e}: {s:#}"),
            _ => return (sim, s),
        }
    }
    unreachable!("the second attempt always returns")
}

#[test]
fn jerk_reports_are_parsed() {
    let l = "WARNING:franka_sim.motion_limits:motion limit violated: joint_motion_generator_acceleration_discontinuity: q_c joint 1 = 7305.77 rad/s^3, limit 5000 rad/s^3 (not enforced)";
    assert!((jerk_ratio(l).unwrap() - 1.461154).abs() < 1e-6);
    assert_eq!(jerk_ratio("nothing here"), None);
}
