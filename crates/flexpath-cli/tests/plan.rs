//! End-to-end tests of `flexpath plan` and `flexpath verify`.
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::PathBuf;
use std::process::{Command, Output};

fn flexpath(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flexpath"))
        .args(args)
        .output()
        .unwrap()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexpath-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn plan_verify_export_and_json_summary() {
    let dir = temp_dir("plan");
    let plan = dir.join("p.fxp");
    let export = dir.join("p.json");
    let out = flexpath(&[
        "plan",
        "--dt",
        "0.02",
        "--q7-samples",
        "240",
        "--out",
        plan.to_str().unwrap(),
        "--export-json",
        export.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let d = s["d"].as_i64().unwrap();
    assert!(d > 0 && d < 20, "d = {d}");
    assert!((s["d_mm_per_step"].as_f64().unwrap() - d as f64 * 2.0).abs() < 1e-9);
    assert!(s["stats"]["nodes_kept"].as_u64().unwrap() > 0);
    let e: serde_json::Value = serde_json::from_slice(&std::fs::read(&export).unwrap()).unwrap();
    assert_eq!(e["d"].as_i64(), Some(d));
    assert_eq!(e["times_s"].as_array().unwrap().len(), 501);

    let out = flexpath(&["verify", plan.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("verified"));

    // Text summary.
    let out = flexpath(&[
        "plan",
        "--dt",
        "0.02",
        "--q7-samples",
        "240",
        "--out",
        plan.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("mm per 20 ms step") && text.contains("peak resident memory"),
        "{text}"
    );

    // A corrupted file is refused with a clear message.
    let mut bytes = std::fs::read(&plan).unwrap();
    let at = bytes.len() / 3;
    bytes[at] ^= 1;
    let bad = dir.join("bad.fxp");
    std::fs::write(&bad, &bytes).unwrap();
    let out = flexpath(&["verify", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("checksum"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_path_files_and_impossible_plans_are_explained() {
    let dir = temp_dir("badpath");
    let csv = dir.join("path.csv");
    std::fs::write(
        &csv,
        "t,x,y,z,qw,qx,qy,qz\n0,0.5,0,0.1,0,1,0,0\n0.01,0.5,0,0.1,0,1,0.5,0\n",
    )
    .unwrap();
    let out = flexpath(&[
        "plan",
        "--path",
        csv.to_str().unwrap(),
        "--out",
        dir.join("x.fxp").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("row 2") && err.contains("quaternion"), "{err}");

    let out = flexpath(&[
        "plan",
        "--offset-range",
        "-0.4,0.4",
        "--q7-samples",
        "60",
        "--out",
        dir.join("x.fxp").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("sampling point") && err.contains("flexpath map"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn map_writes_png_and_svg_figures() {
    let dir = temp_dir("map");
    for color in ["branches", "l"] {
        let out_dir = dir.join(color);
        let out = flexpath(&[
            "map",
            "--dt",
            "0.05",
            "--q7-samples",
            "120",
            "--color",
            color,
            "--out-dir",
            out_dir.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        for name in ["fig3_feasibility_t_q7", "fig4_feasibility_t_y_q7"] {
            let png = std::fs::read(out_dir.join(format!("{name}.png"))).unwrap();
            assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
            let svg = std::fs::read_to_string(out_dir.join(format!("{name}.svg"))).unwrap();
            assert!(svg.contains("<svg") && svg.contains("<rect") && svg.contains("q7 [rad]"));
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn simulate_writes_csv_summary_and_figures() {
    let dir = temp_dir("sim");
    let plan = dir.join("p.fxp");
    let out = flexpath(&[
        "plan",
        "--dt",
        "0.02",
        "--q7-samples",
        "240",
        "--out",
        plan.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    for (comp, offsets) in [("paper", "sine"), ("ruckig", "random")] {
        let sim = dir.join(comp);
        let out = flexpath(&[
            "simulate",
            plan.to_str().unwrap(),
            "--compensator",
            comp,
            "--offsets",
            offsets,
            "--out",
            sim.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(sim.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["finished"], true);
        assert_eq!(s["cycles_over_limit"], 0);
        assert_eq!(s["compensator"], comp);
        for key in ["q", "qd", "qdd", "qddd"] {
            let v = s["max_ratio"][key].as_array().unwrap();
            assert_eq!(v.len(), 7);
            assert!(v.iter().all(|x| x.as_f64().unwrap() <= 1.0));
        }
        let csv = std::fs::read_to_string(sim.join("sim.csv")).unwrap();
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        // t, q/qd/qdd/qddd/qref/qmeas x 7, x y z ex ey ez, three errors, the path distance,
        // path time and rate, point, offset index, offset in metres, three flags, and the
        // force columns (force_n, force_true_n, force_target_n, surface_m, contact).
        assert_eq!(header.len(), 1 + 42 + 6 + 3 + 3 + 6 + 5);
        assert!(header.contains(&"force_true_n") && header.contains(&"contact"));
        assert!(header.contains(&"qddd7") && header.contains(&"error_comp"));
        assert!(header.contains(&"path_distance") && header.contains(&"s"));
        assert!(header.contains(&"qmeas7") && header.contains(&"offset_m"));
        let mut rows = 0u64;
        for l in lines {
            assert_eq!(l.split(',').count(), header.len(), "ragged row: {l}");
            rows += 1;
        }
        assert_eq!(rows, s["cycles"].as_u64().unwrap());
        // The estimate of the unavoidable error never exceeds what the run achieved.
        let bound = s["offset_bound"]["max_m"].as_f64().unwrap();
        let achieved = s["steady_error"]["max_m"].as_f64().unwrap();
        assert!(bound <= achieved, "bound {bound} > achieved {achieved}");
        for f in ["fig7_joints", "fig12_path", "fig13_14_errors"] {
            assert!(
                std::fs::metadata(sim.join(format!("{f}.png")))
                    .unwrap()
                    .len()
                    > 1000
            );
            assert!(
                std::fs::metadata(sim.join(format!("{f}.svg")))
                    .unwrap()
                    .len()
                    > 1000
            );
        }
    }
    // The run's log goes to a temporary file as it runs: without a temporary directory, one
    // clear error that says so.
    let out = Command::new(env!("CARGO_BIN_EXE_flexpath"))
        .args([
            "simulate",
            plan.to_str().unwrap(),
            "--no-plots",
            "--out",
            dir.join("no-tmp").to_str().unwrap(),
        ])
        .env("TMPDIR", "/nonexistent-flexpath-tmp")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("temporary file for the run's log") && e.contains("TMPDIR"),
        "{e}"
    );
    // A plan is refused for another robot.
    let out = flexpath(&[
        "simulate",
        plan.to_str().unwrap(),
        "--robot",
        "fr3",
        "--out",
        dir.join("x").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("made for robot"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn simulate_force_following_on_tissue_and_its_bad_input() {
    let dir = temp_dir("force");
    let plan = dir.join("p.fxp");
    let out = flexpath(&[
        "plan",
        "--dt",
        "0.02",
        "--q7-samples",
        "240",
        "--out",
        plan.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let sim = dir.join("force");
    let out = flexpath(&[
        "simulate",
        plan.to_str().unwrap(),
        "--offsets",
        "force",
        "--tissue",
        "k=1000,b=10",
        "--surface",
        "sine:0.005,4",
        "--force-noise",
        "0.2",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sim.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["finished"], true, "{s:#}");
    assert_eq!(s["cycles_over_limit"], 0);
    let f = &s["force"];
    assert_eq!(f["source"], "tissue model");
    assert!(f["rms_error_n"].as_f64().unwrap() < 0.5, "{f:#}");
    assert_eq!(f["contact_lost_s"].as_f64().unwrap(), 0.0, "{f:#}");
    // The position-only baseline beside it loses contact on the same tissue.
    assert!(
        f["baseline"]["contact_lost_s"].as_f64().unwrap() > 0.5,
        "{f:#}"
    );
    for name in ["fig_force.png", "fig_force.svg", "sim.csv", "view.html"] {
        assert!(sim.join(name).exists(), "{name}");
    }
    // The CSV's force columns: the tissue's force, the target, contact.
    let csv = std::fs::read_to_string(sim.join("sim.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let last: Vec<&str> = lines.nth(5000).unwrap().split(',').collect();
    let fts: f64 = last[col("force_true_n")].parse().unwrap();
    assert!((fts - 5.0).abs() < 1.0, "{fts}");
    assert_eq!(last[col("contact")], "1");
    assert_eq!(last[col("force_target_n")].parse::<f64>().unwrap(), 5.0);
    // Bad input: each refused by name, nothing written.
    for (extra, words) in [
        (&["--tissue", "k=-3"][..], "--tissue"),
        (&["--tissue", "k=0"][..], "stiffness k must be positive"),
        (&["--force-target", "20"][..], "--force-max"),
        (
            &["--surface", "sine:0.05,4"][..],
            "outside the plan's offset band",
        ),
        (&["--surface", "wobble"][..], "--surface"),
        (&["--force-sign", "2"][..], "--force-sign"),
        (&["--force-bias", "1,2"][..], "--force-bias"),
    ] {
        let bad = dir.join("bad");
        let mut args = vec!["simulate", plan.to_str().unwrap(), "--offsets", "force"];
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--out", bad.to_str().unwrap()]);
        let out = flexpath(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(words),
            "{extra:?}: {err}"
        );
        assert!(!bad.join("sim.csv").exists());
    }
    // `run`: bad force settings and sources are refused before anything connects, and the
    // simulation's baseline is not for a robot.
    for (extra, words) in [
        (&["--offsets", "preload"][..], "not for this command"),
        (
            &["--offsets", "force", "--force-source", "tcp://1.2.3.4:5"][..],
            "--force-source must be",
        ),
        (
            &["--offsets", "force", "--force-target", "20"][..],
            "--force-max",
        ),
        (
            &["--offsets", "force", "--force-tare-s", "0"][..],
            "--force-tare-s",
        ),
    ] {
        let mut args = vec!["run", plan.to_str().unwrap(), "--robot-ip", "127.0.0.1"];
        args.extend_from_slice(extra);
        let out = flexpath(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(words),
            "{extra:?}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn baseline_reports_where_it_stops() {
    let dir = temp_dir("baseline");
    let out = flexpath(&[
        "baseline",
        "--path",
        "paper-circle",
        "--dt",
        "0.02",
        "--q7-samples",
        "240",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("STOPPED at t ="));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["finished"], false);
    assert!(s["stop"]["joint"].as_u64().unwrap() >= 1);
    assert!(["position", "velocity", "acceleration", "jerk"]
        .contains(&s["stop"]["limit"].as_str().unwrap()));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_plan_runs_on_its_own_robot_and_is_refused_for_another() {
    let dir = temp_dir("fr3");
    let plan = dir.join("fr3.fxp");
    let out = flexpath(&[
        "plan",
        "--robot",
        "fr3",
        "--dt",
        "0.02",
        "--q7-samples",
        "240",
        "--out",
        plan.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Without --robot, simulate uses the plan's robot (the FR3, with its limits).
    let sim = dir.join("sim");
    let out = flexpath(&[
        "simulate",
        plan.to_str().unwrap(),
        "--offsets",
        "sine",
        "--no-plots",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sim.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["cycles_over_limit"], 0);
    // --no-plots says what it wrote, and wrote no figure or view.
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("sim.csv and summary.json (no figures: --no-plots)")
            && !said.contains("view.html"),
        "{said}"
    );
    assert!(!sim.join("view.html").exists() && !sim.join("fig_tracking.png").exists());
    // The baseline from the plan file also runs the plan's robot (its start configuration
    // read from the file), and refuses another.
    let base = dir.join("base");
    let out = flexpath(&[
        "baseline",
        plan.to_str().unwrap(),
        "--time-scale",
        "2",
        "--out",
        base.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let b: serde_json::Value =
        serde_json::from_slice(&std::fs::read(base.join("summary.json")).unwrap()).unwrap();
    assert!(
        b["time_scale"] == 2.0 && b["stop"]["limit"].is_string(),
        "{b}"
    );
    let out = flexpath(&[
        "baseline",
        plan.to_str().unwrap(),
        "--robot",
        "panda",
        "--out",
        base.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("made for robot `fr3`"));
    // A limit fraction outside (0, 1] is refused.
    let out = flexpath(&[
        "simulate",
        plan.to_str().unwrap(),
        "--limit-use",
        "1.5",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--limit-use"));
    // Named as another robot, it is refused with both names.
    let out = flexpath(&[
        "simulate",
        plan.to_str().unwrap(),
        "--robot",
        "panda",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("fr3") && err.contains("panda"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn send_offsets_sends_csv_and_stdin_as_datagrams() {
    use flexpath_rt::executor::Offset;
    use flexpath_rt::udp::Datagram;
    use std::io::Write;
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .unwrap();
    let url = format!("udp://{}", rx.local_addr().unwrap());
    let dir = temp_dir("send");
    let csv = dir.join("y.csv");
    std::fs::write(&csv, "t,y\n0.0,0.001\n0.01,-0.002\n0.02,0.003\n").unwrap();
    let out = flexpath(&["send-offsets", &url, "--csv", csv.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut buf = [0u8; 64];
    let mut got = Vec::new();
    for _ in 0..3 {
        let n = rx.recv(&mut buf).unwrap();
        got.push(Datagram::decode(&buf[..n]).unwrap());
    }
    assert_eq!(
        got.iter().map(|d| d.offset).collect::<Vec<_>>(),
        vec![
            Offset::Metres(0.001),
            Offset::Metres(-0.002),
            Offset::Metres(0.003)
        ]
    );
    assert!(got.windows(2).all(|w| w[1].seq > w[0].seq));
    assert!(got.iter().all(|d| d.sent_unix_ns > 0));

    let mut child = Command::new(env!("CARGO_BIN_EXE_flexpath"))
        .args(["send-offsets", &url, "--stdin"])
        .stdin(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(b"0.004\n# a comment\n-0.005\n")
        .unwrap();
    assert!(child.wait().unwrap().success());
    for want in [0.004, -0.005] {
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(
            Datagram::decode(&buf[..n]).unwrap().offset,
            Offset::Metres(want)
        );
    }
    // A bad line is named.
    let mut child = Command::new(env!("CARGO_BIN_EXE_flexpath"))
        .args(["send-offsets", &url, "--stdin"])
        .stdin(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(b"0.001\nabc\n")
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 2"));
    // (The line before the bad one went out.)
    let n = rx.recv(&mut buf).unwrap();
    assert_eq!(
        Datagram::decode(&buf[..n]).unwrap().offset,
        Offset::Metres(0.001)
    );
    // --force: force datagrams (an external sensor's), from a `t,f` CSV; a wrong header or
    // row is named.
    let forces = dir.join("f.csv");
    std::fs::write(&forces, "# newtons\nt,f\n0.0,4.5\n0.01,5.25\n").unwrap();
    let out = flexpath(&[
        "send-offsets",
        &url,
        "--force",
        "--csv",
        forces.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for want in [4.5, 5.25] {
        let n = rx.recv(&mut buf).unwrap();
        let d = flexpath_rt::udp::ForceDatagram::decode(&buf[..n]).unwrap();
        assert_eq!(d.force_n, want);
        assert!(
            Datagram::decode(&buf[..n]).is_err(),
            "a force datagram is no offset"
        );
    }
    for (text, words) in [
        ("t,y\n0,1\n", "header must be `t,f`"),
        ("t,f\n0,1\nx,2\n", "row 2"),
    ] {
        std::fs::write(&forces, text).unwrap();
        let out = flexpath(&[
            "send-offsets",
            &url,
            "--force",
            "--csv",
            forces.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(words),
            "{text:?}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn keys_authenticate_live_inputs_and_an_open_port_needs_one() {
    use flexpath_rt::executor::Offset;
    use flexpath_rt::udp::{Datagram, ForceDatagram, Key, SEALED_LEN};
    let dir = temp_dir("keys");
    let key = dir.join("probe.key");
    let out = flexpath(&["keygen", key.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&key).unwrap();
    assert_eq!(text.len(), 65, "64 hex digits and a newline: {text:?}");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&key).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{mode:o}");
    }
    // Two keys from two runs differ; an existing key is not replaced without --force.
    let out = flexpath(&["keygen", key.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"));
    let out = flexpath(&["keygen", key.to_str().unwrap(), "--force"]);
    assert!(out.status.success());
    assert_ne!(std::fs::read_to_string(&key).unwrap(), text);
    let k = Key::read_file(&key).unwrap();

    // send-offsets --key: 64-byte datagrams whose tags check with the key, with sequence
    // numbers from the clock (above those of an earlier sender).
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .unwrap();
    let url = format!("udp://{}", rx.local_addr().unwrap());
    let csv = dir.join("y.csv");
    std::fs::write(&csv, "t,y\n0.0,0.001\n0.01,-0.002\n").unwrap();
    let k_arg = key.to_str().unwrap();
    let out = flexpath(&[
        "send-offsets",
        &url,
        "--csv",
        csv.to_str().unwrap(),
        "--key",
        k_arg,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("sent 2 authenticated datagrams"), "{err}");
    assert!(!err.contains("warning"), "{err}");
    let mut buf = [0u8; 128];
    let mut seqs = Vec::new();
    for want in [0.001, -0.002] {
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(n, SEALED_LEN);
        let d = Datagram::decode(k.open(&buf[..n]).unwrap()).unwrap();
        assert_eq!(d.offset, Offset::Metres(want));
        seqs.push(d.seq);
        assert!(Key::from_bytes(&[0; 32]).open(&buf[..n]).is_err());
    }
    assert!(seqs[0] > 1_600_000_000_000_000, "{seqs:?}");
    // A key others can read: a warning; forces too.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    }
    let forces = dir.join("f.csv");
    std::fs::write(&forces, "t,f\n0.0,4.5\n").unwrap();
    let out = flexpath(&[
        "send-offsets",
        &url,
        "--force",
        "--csv",
        forces.to_str().unwrap(),
        "--key",
        k_arg,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    #[cfg(unix)]
    assert!(
        err.contains("accessible to other users") && err.contains("chmod 600"),
        "{err}"
    );
    let n = rx.recv(&mut buf).unwrap();
    let f = ForceDatagram::decode(k.open(&buf[..n]).unwrap()).unwrap();
    assert_eq!(f.force_n, 4.5);
    let junk = dir.join("junk.key");
    std::fs::write(&junk, "not a key\n").unwrap();
    let out = flexpath(&[
        "send-offsets",
        &url,
        "--stdin",
        "--key",
        junk.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("64 hexadecimal digits") && err.contains("junk.key"),
        "{err}"
    );

    // `run`: listening beyond loopback without a key is refused, and so are a key without a
    // live input and a key without a time window (all before anything connects).
    let plan = dir.join("p.fxp");
    let out = flexpath(&[
        "plan",
        "--dt",
        "0.02",
        "--q7-samples",
        "240",
        "--out",
        plan.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    for (extra, words) in [
        (&["--offsets", "udp://0.0.0.0:39817"][..], "without a key"),
        (
            &[
                "--offsets",
                "force",
                "--force-source",
                "udp://0.0.0.0:39818",
            ][..],
            "without a key",
        ),
        (
            &["--offsets", "sine", "--key", k_arg][..],
            "--key authenticates live inputs",
        ),
        (
            &[
                "--offsets",
                "udp://0.0.0.0:39819",
                "--key",
                k_arg,
                "--offset-max-age-ms",
                "0",
            ][..],
            "time window",
        ),
        (
            &["--offsets", "udp://:39820", "--key", "/nonexistent/k"][..],
            "cannot read key file /nonexistent/k",
        ),
    ] {
        let mut args = vec!["run", plan.to_str().unwrap(), "--robot-ip", "127.0.0.1"];
        args.extend_from_slice(extra);
        let out = flexpath(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(words),
            "{extra:?}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A bed under the circle and a lamp head where the elbow of some IK solutions goes.
const SCENE: &str = r#"
[[object]]
name = "bed"
shape = "box"
center = [0.6, 0.0, -0.05]
half_extents = [0.3, 0.5, 0.05]

[[object]]
name = "lamp head"
shape = "sphere"
center = [0.4, 0.25, 0.45]
radius = 0.05
"#;

#[test]
fn scenes_are_planned_for_verified_and_enforced_on_runs() {
    let dir = temp_dir("scene");
    let scene = dir.join("scene.toml");
    std::fs::write(&scene, SCENE).unwrap();
    let grid = ["--dt", "0.02", "--q7-samples", "240"];
    let free = dir.join("free.fxp");
    let mut args = vec!["plan"];
    args.extend(grid);
    args.extend(["-o", free.to_str().unwrap()]);
    assert!(flexpath(&args).status.success());
    // The plan made without the scene goes too close to the lamp: refused by simulate.
    let out = flexpath(&[
        "simulate",
        free.to_str().unwrap(),
        "--scene",
        scene.to_str().unwrap(),
        "--no-plots",
        "-o",
        dir.join("sim-free").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("was not made for scene") && err.contains("lamp head"),
        "{err}"
    );

    // With the scene: verified, and the run measures every command's clearance.
    let safe = dir.join("safe.fxp");
    let mut args = vec!["plan"];
    args.extend(grid);
    args.extend([
        "--scene",
        scene.to_str().unwrap(),
        "-o",
        safe.to_str().unwrap(),
    ]);
    let out = flexpath(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = flexpath(&["verify", safe.to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(r["min_clearance_m"].as_f64().unwrap() >= 0.03);
    assert!(r["edges_certified"].as_u64().unwrap() > 0);
    let sim = dir.join("sim-safe");
    let out = flexpath(&[
        "simulate",
        safe.to_str().unwrap(),
        "--scene",
        scene.to_str().unwrap(),
        "--offsets",
        "sine",
        "--no-plots",
        "-o",
        sim.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sim.join("summary.json")).unwrap()).unwrap();
    assert!(
        s["clearance"]["min_scene_m"].as_f64().unwrap() > 0.0,
        "{}",
        s["clearance"]
    );

    // The strict guard: every command keeps a certified way to rest. On this fast circle its
    // conservative brake bound asks for a stop along the path (a failed run, exit 1), and
    // every command of the run and of the stop keeps the clearance, certified.
    let strict = dir.join("sim-strict");
    let out = flexpath(&[
        "simulate",
        safe.to_str().unwrap(),
        "--scene",
        scene.to_str().unwrap(),
        "--offsets",
        "sine",
        "--guard-strict",
        "--no-plots",
        "-o",
        strict.to_str().unwrap(),
    ]);
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(strict.join("summary.json")).unwrap()).unwrap();
    let reason = s["stop"]["reason"].as_str().unwrap();
    assert!(
        out.status.success() || reason.contains("strict guard"),
        "{reason}"
    );
    assert_eq!(s["clearance"]["below"], 0, "{}", s["clearance"]);
    assert!(s["clearance"]["certified_margin_m"].as_f64().unwrap() >= 0.0);
    assert!(s["guard_margin_m"].as_f64().unwrap() >= 0.0, "{s}");

    // Asked of a plan with no collision checking (and no --scene), the strict guard would
    // guard nothing: refused by name.
    let bare = dir.join("bare.fxp");
    let mut args = vec!["plan"];
    args.extend(grid);
    args.extend(["--no-self-collision", "-o", bare.to_str().unwrap()]);
    assert!(flexpath(&args).status.success());
    let out = flexpath(&[
        "simulate",
        bare.to_str().unwrap(),
        "--guard-strict",
        "--no-plots",
        "-o",
        dir.join("sim-bare").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("--guard-strict needs a clearance guard"),
        "{err}"
    );

    // A malformed scene names the file, the object and the field.
    std::fs::write(&scene, SCENE.replace("radius = 0.05", "radius = \"big\"")).unwrap();
    let bad = dir.join("x.fxp");
    let mut args = vec!["plan"];
    args.extend(grid);
    args.extend([
        "--scene",
        scene.to_str().unwrap(),
        "-o",
        bad.to_str().unwrap(),
    ]);
    let out = flexpath(&args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("scene.toml") && err.contains("object 2 (\"lamp head\"), field radius"),
        "{err}"
    );
}

/// Plans the paper circle for `robot` with `extra` plan options (at dt 0.02 s and 240
/// parameter samples), checks its parameter and `d >= min_d`, verifies it and simulates it
/// under sine offsets: finished, no cycle over a limit, on the offset path. Returns the
/// directory and the plan file.
fn plans_verifies_and_simulates(
    robot: &str,
    extra: &[&str],
    param: &str,
    min_d: i64,
) -> (std::path::PathBuf, std::path::PathBuf) {
    let name = std::path::Path::new(robot)
        .file_stem()
        .unwrap()
        .to_str()
        .unwrap();
    let dir = temp_dir(&format!("{name}-run"));
    let plan = dir.join("p.fxp");
    let mut args = vec!["plan", "--robot", robot];
    args.extend_from_slice(extra);
    args.extend_from_slice(&[
        "--dt",
        "0.02",
        "--samples",
        "240",
        "--out",
        plan.to_str().unwrap(),
        "--json",
    ]);
    let out = flexpath(&args);
    assert!(
        out.status.success(),
        "{robot}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["robot"], name);
    assert_eq!(s["param"], param);
    assert!(s["d"].as_i64().unwrap() >= min_d, "{s}");
    let out = flexpath(&["verify", plan.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{robot}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sim = dir.join("sim");
    let out = flexpath(&[
        "simulate",
        plan.to_str().unwrap(),
        "--offsets",
        "sine",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{robot}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sim.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["finished"], true, "{robot}: {summary}");
    assert_eq!(summary["cycles_over_limit"], 0, "{robot}: {summary}");
    assert!(
        summary["path_distance"]["max_m"].as_f64().unwrap() < 1e-9,
        "{robot}: {}",
        summary["path_distance"]
    );
    (dir, plan)
}

#[test]
fn the_iiwa_plans_verifies_and_simulates_and_run_refuses_it() {
    let (dir, plan) = plans_verifies_and_simulates("iiwa14", &["--probe-turns", "0.75"], "psi", 0);
    // The baseline follower on the iiwa plan (its robot is the plan's).
    let base = dir.join("baseline");
    let out = flexpath(&[
        "baseline",
        plan.to_str().unwrap(),
        "--out",
        base.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(base.join("summary.json").exists());
    // `run` drives Franka arms only, and says so.
    let out = flexpath(&["run", plan.to_str().unwrap(), "--robot-ip", "127.0.0.1"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("Franka") && err.contains("FRI"), "{err}");
    // The unturned paper circle names where the iiwa runs out of joint range.
    let out = flexpath(&[
        "plan",
        "--robot",
        "iiwa14",
        "--dt",
        "0.02",
        "--samples",
        "240",
        "--out",
        dir.join("q.fxp").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("sampling point"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The xArm7 (built in, IK by the locked-joint solver with q7 locked) plans the paper circle
/// moved to (0.45, 0, 0.3) m (at the paper's centre its d is 0: the circle lies at the edge
/// of its reach), verifies, and simulates on the offset path within its limits.
#[test]
fn the_xarm7_plans_verifies_and_simulates() {
    let (dir, _) =
        plans_verifies_and_simulates("xarm7", &["--circle-center", "0.45,0,0.3"], "q7", 1);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The Kinova Gen3 (built in, q3 locked: a parameter that is not the last joint, which the
/// verifier and the executor must take from the plan) plans the paper circle moved to
/// (0.5, 0, 0.2) m with 0.75 probe turns, verifies, and simulates on the offset path.
#[test]
fn the_gen3_plans_verifies_and_simulates() {
    let (dir, _) = plans_verifies_and_simulates(
        "gen3",
        &["--circle-center", "0.5,0,0.2", "--probe-turns", "0.75"],
        "q3",
        1,
    );
    // At 360 samples of q3 (0.0175 rad apart) and 10 ms (0.014 rad at 1.3963 rad/s) no edge
    // can change q3: `plan` says so before planning, and which sample count would not.
    let out = flexpath(&[
        "plan",
        "--robot",
        "gen3",
        "--circle-center",
        "0.5,0,0.2",
        "--tmax",
        "0.1",
        "--samples",
        "360",
        "--out",
        dir.join("frozen.fxp").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("warning: q3 cannot change along the path")
            && err.contains("0 % of its velocity limit")
            && err.contains("--samples 451 would allow 100.0 %"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A Sawyer (the standard DH table of the Robotics Toolbox; no closed form fits it with any
/// joint locked): the numeric locked-joint IK with q7 locked plans the paper circle moved to
/// (0.6, 0, 0.3) m with 0.75 probe turns, verifies (the verifier checks every node's pose
/// with its own FK), and simulates on the offset path, the executor following the branch by
/// Newton steps.
#[test]
fn a_sawyer_plans_verifies_and_simulates_with_the_numeric_ik() {
    let robot = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../flexpath-core/tests/data/sawyer-dh.toml"
    );
    let (dir, _) = plans_verifies_and_simulates(
        robot,
        // Seven offsets instead of 21: the numeric IK's grid takes 28 s instead of 77 s.
        &[
            "--circle-center",
            "0.6,0,0.3",
            "--probe-turns",
            "0.75",
            "--offset-steps",
            "3",
        ],
        "q7",
        1,
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A robot file with a `[base]` transform (a Panda on a tilted, shifted mount, as an imported
/// URDF may have): the Franka solver refuses it, the locked-joint solver takes q7, and the
/// plan verifies (the verifier's own FK starts at the base too) and simulates on the path.
#[test]
fn a_robot_with_a_base_transform_plans_verifies_and_simulates() {
    let dir = temp_dir("tilted");
    let out = flexpath(&["robot", "--robot", "panda"]);
    assert!(out.status.success());
    let (c, s) = (0.02f64.cos(), 0.02f64.sin());
    let text = String::from_utf8_lossy(&out.stdout)
        .replace("name = \"panda\"", "name = \"tilted\"")
        + &format!(
            "\n[base]\ntranslation_m = [0.02, -0.01, 0.03]\nrotation_wxyz = [{c}, {}, {}, 0.0]\n",
            0.6 * s,
            0.8 * s
        );
    let file = dir.join("tilted.toml");
    std::fs::write(&file, text).unwrap();
    let (run, _) = plans_verifies_and_simulates(file.to_str().unwrap(), &[], "q7", 1);
    let _ = std::fs::remove_dir_all(&run);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_plan_is_written_whole_or_not_at_all() {
    let dir = temp_dir("plan-write");
    let plan = dir.join("p.fxp");
    let args = |out: &str| {
        vec![
            "plan".to_string(),
            "--dt".into(),
            "0.02".into(),
            "--q7-samples".into(),
            "240".into(),
            "--out".into(),
            out.to_string(),
        ]
    };
    let run = |a: &[String], tmpdir: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_flexpath"));
        c.args(a);
        if let Some(t) = tmpdir {
            c.env("TMPDIR", t);
        }
        c.output().unwrap()
    };
    // Written block by block as it is planned: the same file as the plan held whole (which
    // --export-json makes).
    let out = run(&args(plan.to_str().unwrap()), None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let whole = dir.join("whole.fxp");
    let mut a = args(whole.to_str().unwrap());
    a.extend([
        "--export-json".into(),
        dir.join("w.json").to_str().unwrap().into(),
    ]);
    assert!(run(&a, None).status.success());
    assert!(std::fs::read(&plan).unwrap() == std::fs::read(&whole).unwrap());
    #[cfg(unix)]
    {
        // With the permissions of any file written there (not the temporary file's own).
        use std::os::unix::fs::PermissionsExt;
        let other = dir.join("other");
        std::fs::write(&other, b"x").unwrap();
        let mode = |f: &std::path::Path| std::fs::metadata(f).unwrap().permissions().mode();
        assert_eq!(mode(&plan), mode(&other));
        std::fs::remove_file(other).unwrap();
    }
    let before = std::fs::read(&plan).unwrap();
    // A missing temporary directory: one clear error, and the existing plan file unchanged.
    let out = run(
        &args(plan.to_str().unwrap()),
        Some("/nonexistent-flexpath-tmp"),
    );
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("/nonexistent-flexpath-tmp") && e.contains("TMPDIR"),
        "{e}"
    );
    assert!(std::fs::read(&plan).unwrap() == before);
    // An output directory that does not exist: named, before any planning.
    let out = run(&args("/nonexistent-flexpath-dir/p.fxp"), None);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("cannot write /nonexistent-flexpath-dir/p.fxp"),
        "{e}"
    );
    // Nothing left beside the plan but what was asked for.
    let mut left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    left.sort();
    assert_eq!(left, ["p.fxp", "w.json", "whole.fxp"]);
    std::fs::remove_dir_all(dir).unwrap();
}
