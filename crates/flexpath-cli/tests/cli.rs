//! End-to-end tests of the `flexpath` binary's fk/ik/robot commands.
#![allow(clippy::unwrap_used, missing_docs)]

use std::io::Write;
use std::process::{Command, Output, Stdio};

fn flexpath(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_flexpath"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    child.wait_with_output().unwrap()
}

fn json_lines(out: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

const READY: &str =
    "0,-0.7853981633974483,0,-2.356194490192345,0,1.5707963267948966,0.7853981633974483";

#[test]
fn fk_single_query_gives_the_ready_pose() {
    let out = flexpath(&["fk", "--q", READY], "");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = &json_lines(&out)[0];
    let pose: Vec<f64> = serde_json::from_value(v["pose"].clone()).unwrap();
    assert_eq!(pose.len(), 16);
    assert!((pose[3] - 0.306891).abs() < 1e-6 && (pose[11] - 0.590282).abs() < 1e-6);
    assert_eq!(v["jacobian"].as_array().unwrap().len(), 42);
    assert!((v["manipulability"].as_f64().unwrap() - 0.0802).abs() < 1e-3);
}

#[test]
fn batch_fk_then_ik_recovers_every_configuration() {
    let qs: Vec<[f64; 7]> = (0..50)
        .map(|k| {
            let t = f64::from(k) / 50.0;
            [
                -2.0 + 4.0 * t,
                -1.0 + 1.5 * t,
                1.0 - 2.0 * t,
                -2.8 + 2.0 * t,
                -1.0 + 2.0 * t,
                0.5 + 2.5 * t,
                -2.0 + 4.0 * t,
            ]
        })
        .collect();
    let fk_in: String = qs
        .iter()
        .map(|q| format!("{{\"q\":{}}}\n", serde_json::to_string(q).unwrap()))
        .collect();
    let fk_out = flexpath(&["fk"], &fk_in);
    assert!(fk_out.status.success());
    let poses = json_lines(&fk_out);
    assert_eq!(poses.len(), qs.len());
    let ik_in: String = poses
        .iter()
        .zip(&qs)
        .map(|(p, q)| {
            format!(
                "{{\"pose\":{},\"q7\":{},\"q1_ref\":{}}}\n",
                p["pose"], q[6], q[0]
            )
        })
        .collect();
    let ik_out = flexpath(&["ik"], &ik_in);
    assert!(ik_out.status.success());
    for (v, q) in json_lines(&ik_out).iter().zip(&qs) {
        let sols = v["solutions"].as_array().unwrap();
        let best = sols
            .iter()
            .map(|s| {
                let sq: [f64; 7] = serde_json::from_value(s["q"].clone()).unwrap();
                sq.iter()
                    .zip(q)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-8, "{q:?}: {best}");
        assert!(sols
            .iter()
            .all(|s| s["branch"].as_str().unwrap().len() == 6));
    }
}

#[test]
fn bad_lines_are_reported_by_number_and_the_batch_goes_on() {
    let good = r#"{"pose":[1,0,0,0.5,0,-1,0,0,0,0,-1,0.3,0,0,0,1],"q7":0.3}"#;
    let input = [
        good,
        "this is not json",
        r#"{"pose":[1,0,0,0.5,0,-1,0,0,0,0,-1,0.3,0,0,0,1],"q7":NaN}"#,
        r#"{"pose":[1,0.01,0,0.5,0,-1,0,0,0,0,-1,0.3,0,0,0,1],"q7":0.3}"#,
        "",
        r#"{"pose":[1,0,0,0.5,0,-1,0,0,0,0,-1,0.3,0,0,0,1],"q7":0.3,"extra":1}"#,
        good,
    ]
    .join("\n");
    let out = flexpath(&["ik"], &input);
    assert_eq!(out.status.code(), Some(1), "some line failed: exit code 1");
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 6, "blank lines produce no output");
    assert!(!lines[0]["solutions"].as_array().unwrap().is_empty());
    for (v, n) in lines[1..5].iter().zip([2, 3, 4, 6]) {
        assert_eq!(v["line"], n);
    }
    assert!(lines[2]["error"].as_str().unwrap().contains("NaN"));
    assert!(lines[3]["error"]
        .as_str()
        .unwrap()
        .contains("not a rotation"));
    assert!(lines[4]["error"].as_str().unwrap().contains("extra"));
    assert!(lines[5]["solutions"].is_array(), "processing went on");
    let stderr = String::from_utf8_lossy(&out.stderr);
    for n in [2, 3, 4, 6] {
        assert!(stderr.contains(&format!("line {n}:")), "{stderr}");
    }
}

#[test]
fn unreachable_pose_gives_an_empty_solution_list() {
    let out = flexpath(
        &[
            "ik",
            "--pose",
            "1,0,0,2.0,0,-1,0,0,0,0,-1,0.3,0,0,0,1",
            "--q7",
            "0.3",
        ],
        "",
    );
    assert!(out.status.success());
    assert_eq!(
        json_lines(&out)[0]["solutions"].as_array().unwrap().len(),
        0
    );
}

#[test]
fn robot_files_round_trip_and_errors_name_the_field() {
    let dir = std::env::temp_dir().join(format!("flexpath-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (format, ext) in [("toml", "toml"), ("json", "json")] {
        let out = flexpath(&["robot", "--robot", "fr3", "--format", format], "");
        assert!(out.status.success());
        let path = dir.join(format!("fr3.{ext}"));
        std::fs::write(&path, &out.stdout).unwrap();
        let fk = flexpath(&["fk", "--robot", path.to_str().unwrap(), "--q", READY], "");
        let fk_builtin = flexpath(&["fk", "--robot", "fr3", "--q", READY], "");
        assert!(fk.status.success());
        assert_eq!(fk.stdout, fk_builtin.stdout);
    }
    let text = String::from_utf8(flexpath(&["robot"], "").stdout).unwrap();
    let broken = text.replacen("qd_max_rad_s = [2.175", "qd_max_rad_s = [-2.175", 1);
    assert_ne!(broken, text);
    let path = dir.join("broken.toml");
    std::fs::write(&path, broken).unwrap();
    let out = flexpath(&["fk", "--robot", path.to_str().unwrap(), "--q", READY], "");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("limits.qd_max_rad_s[0]"), "{stderr}");
    let out = flexpath(&["fk", "--robot", "no-such-robot", "--q", READY], "");
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn comma_lists_may_start_with_a_negative_number() {
    let out = flexpath(&["fk", "--q", "-0.5,-0.6,0.2,-2.2,0.3,1.7,-0.5"], "");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = flexpath(
        &[
            "ik",
            "--pose",
            "-1,0,0,0.5,0,1,0,0,0,0,-1,0.3,0,0,0,1",
            "--q7",
            "-0.3",
        ],
        "",
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn kuka_fk_names_psi_and_ik_takes_param_and_recovers_the_configuration() {
    let q = [0.3, 0.6, -0.2, -1.4, 0.4, 1.1, 0.2];
    let q_arg = q.map(|v| v.to_string()).join(",");
    for robot in ["iiwa7", "iiwa14", "med7", "med14"] {
        let out = flexpath(&["fk", "--robot", robot, "--q", &q_arg], "");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v = &json_lines(&out)[0];
        assert_eq!(v["param_name"], "psi");
        assert_eq!(v["branch"], "A-B+C+");
        let psi = v["param"].as_f64().unwrap();
        let pose: Vec<f64> = serde_json::from_value(v["pose"].clone()).unwrap();
        let req = serde_json::json!({"pose": pose, "param": psi}).to_string();
        let out = flexpath(&["ik", "--robot", robot], &req);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let sols = json_lines(&out)[0]["solutions"].as_array().unwrap().clone();
        assert_eq!(sols.len(), 8, "{robot}");
        let own = sols.iter().find(|s| s["branch"] == "A-B+C+").unwrap();
        let got: Vec<f64> = serde_json::from_value(own["q"].clone()).unwrap();
        assert!(
            got.iter().zip(q).all(|(a, b)| (a - b).abs() < 1e-9),
            "{got:?}"
        );
        // "q7" is the Franka arms' name; a KUKA request with it is refused by name.
        let req = serde_json::json!({"pose": pose, "q7": psi}).to_string();
        let out = flexpath(&["ik", "--robot", robot], &req);
        assert!(!out.status.success());
        assert!(String::from_utf8_lossy(&out.stderr).contains("psi"));
    }
    // The Franka arms report q7 as their parameter and still take "q7".
    let out = flexpath(&["fk", "--q", READY], "");
    let v = &json_lines(&out)[0];
    assert_eq!(v["param_name"], "q7");
    assert!((v["param"].as_f64().unwrap() - std::f64::consts::FRAC_PI_4).abs() < 1e-15);
}

/// A robot file that asks for the locked-joint solver (`[ik] locked_joint = 3` on the iiwa 14):
/// `fk` names q3 as the parameter, `ik` at that q3 gives the configuration back, and a joint
/// outside 1..7 is refused by name.
#[test]
fn a_robot_file_chooses_the_locked_joint_solver() {
    let dir = std::env::temp_dir().join(format!("flexpath-locked-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base = String::from_utf8(flexpath(&["robot", "--robot", "iiwa14"], "").stdout).unwrap();
    let file = dir.join("iiwa14-q3.toml");
    std::fs::write(
        &file,
        format!(
            "{}\n[ik]\nlocked_joint = 3\n",
            base.replace("name = \"iiwa14\"", "name = \"iiwa14-q3\"")
        ),
    )
    .unwrap();
    let robot = file.to_str().unwrap();
    let q = "0.3,0.6,-0.2,-1.4,0.4,1.1,0.2";
    let out = flexpath(&["fk", "--robot", robot, "--q", q], "");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fk = &json_lines(&out)[0];
    assert_eq!(fk["param_name"], "q3", "{fk}");
    assert!((fk["param"].as_f64().unwrap() + 0.2).abs() < 1e-15, "{fk}");
    let pose: Vec<String> = fk["pose"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.to_string())
        .collect();
    let out = flexpath(
        &[
            "ik",
            "--robot",
            robot,
            "--pose",
            &pose.join(","),
            "--param",
            "-0.2",
        ],
        "",
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sols = json_lines(&out)[0]["solutions"].as_array().unwrap().clone();
    let want: Vec<f64> = q.split(',').map(|x| x.parse().unwrap()).collect();
    assert!(
        sols.iter().any(
            |s| s["q"]
                .as_array()
                .unwrap()
                .iter()
                .zip(&want)
                .all(|(a, b)| (a.as_f64().unwrap() - b).abs() < 1e-9)
        ),
        "{sols:?}"
    );
    std::fs::write(&file, format!("{base}\n[ik]\nlocked_joint = 8\n")).unwrap();
    let out = flexpath(&["fk", "--robot", robot, "--q", q], "");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("ik.locked_joint") && err.contains("8"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
