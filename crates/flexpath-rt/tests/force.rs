//! Force following on the paper circle against simulated tissue: the goals of issue 21
//! (breathing on soft, central and stiff tissue, sensor noise, contact loss, a surface that
//! advances into the probe), the position-only baseline beside it, the ceiling's stop, lost
//! force samples, and the guarantee (offsets within the band and within d per interval).
#![allow(clippy::unwrap_used, missing_docs)]

use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

use flexpath_core::path::Path;
use flexpath_core::plan::{plan, GridSpec, NoProgress, Plan, PlanConfig};
use flexpath_core::RobotModel;
use flexpath_rt::contact::{ContactRobot, ContactSim};
use flexpath_rt::control::OffsetSource;
use flexpath_rt::force::{
    ForceConfig, ForceCounts, ForceFollower, ForceStop, Observation, Surface, Tissue, TissueLaw,
};
use flexpath_rt::setup::{tissue_run, ExecOptions, TissueSource};
use flexpath_rt::sim::{self, CycleLog, FixedOffset, RunResult};

/// The paper circle with offsets of -40..40 mm (deep enough for 300 N/m under +-10 mm of
/// breathing), 720 q7 samples.
fn circle() -> &'static Plan {
    static PLAN: OnceLock<Plan> = OnceLock::new();
    PLAN.get_or_init(|| {
        let cfg = PlanConfig {
            grid: GridSpec {
                offset_min_m: -0.04,
                offset_max_m: 0.04,
                param_samples: 720,
                ..GridSpec::default()
            },
            ..PlanConfig::default()
        };
        let path = Path::paper_circle(10.0, 0.01).unwrap();
        plan(&RobotModel::panda(), &path, &cfg, &mut NoProgress)
            .unwrap()
            .0
    })
}

fn kv(k: f64) -> Tissue {
    Tissue {
        law: TissueLaw::KelvinVoigt,
        k,
        b: 10.0,
    }
}

const BREATHING: Surface = Surface::Sine {
    amplitude_m: 0.01,
    period_s: 4.0,
};

/// Runs the plan on `tissue` under `surface` with force following (`cfg`), or with a fixed
/// offset (`preload`, metres): the run and, for force following, the loop's counters.
fn run_on(
    tissue: Tissue,
    surface: Surface,
    noise_n: f64,
    cfg: ForceConfig,
    preload: Option<f64>,
) -> (RunResult, Option<ForceCounts>) {
    let p = circle();
    let model = RobotModel::panda();
    let csim = ContactSim {
        tissue,
        surface,
        noise_n,
        seed: 3,
        ..ContactSim::default()
    };
    let exec = ExecOptions::default();
    let options = Default::default();
    match preload {
        None => tissue_run(
            p,
            &model,
            &exec,
            &csim,
            TissueSource::Force(cfg),
            &options,
            &AtomicBool::new(false),
        )
        .unwrap(),
        Some(y) => {
            // A fixed offset of exactly y (not the preload the setup would size).
            let q0 = p.nodes[p.start as usize].q;
            let (mut comp, interp) = exec.compensator(model.limits(), q0).unwrap();
            let mut robot = ContactRobot::new(&model, &p.path, q0, csim);
            let never = AtomicBool::new(false);
            let r = sim::simulate_on(
                p,
                model.limits(),
                comp.as_mut(),
                &mut FixedOffset(y),
                &mut robot,
                interp,
                &exec.timing().unwrap(),
                &options,
                &never,
            )
            .unwrap();
            (r, None)
        }
    }
}

struct Stats {
    rms: f64,
    max: f64,
    min: f64,
    lost_ms: usize,
}

/// The tissue's force after it first reached the target.
fn stats(log: &[CycleLog], from: usize) -> Stats {
    let (mut se, mut n, mut max, mut min, mut lost) = (0.0, 0, 0.0f64, f64::INFINITY, 0);
    for c in &log[from..] {
        let f = c.force_true_n;
        se += (f - 5.0).powi(2);
        n += 1;
        max = max.max(f);
        min = min.min(f);
        lost += usize::from(f < 1.0);
    }
    Stats {
        rms: (se / n as f64).sqrt(),
        max,
        min,
        lost_ms: lost,
    }
}

fn first_contact(log: &[CycleLog]) -> usize {
    log.iter().position(|c| c.force_true_n >= 5.0).unwrap()
}

/// What the plan guarantees: every offset handed over inside the band and within d steps of
/// the last one, never clamped; no cycle over a limit; the run to the end.
fn check_guarantee(r: &RunResult) {
    let p = circle();
    assert_eq!(r.violation_cycles, 0, "{}", r.stop_reason);
    assert_eq!(r.clamps, 0);
    assert_eq!(r.manifold_fallbacks, 0);
    let g = &p.grid;
    let half = 0.5 * (g.offset_max_m - g.offset_min_m) / (2.0 * g.offset_steps as f64);
    for c in &r.log {
        assert!(c.offset_m >= g.offset_min_m - half && c.offset_m <= g.offset_max_m + half);
    }
    for w in r.log.windows(2) {
        assert!((w[1].offset_index - w[0].offset_index).abs() <= p.d);
    }
}

#[test]
fn breathing_on_central_tissue_holds_the_target_and_the_baseline_does_not() {
    let (r, f) = run_on(kv(1000.0), BREATHING, 0.0, ForceConfig::default(), None);
    assert!(r.finished, "{}", r.stop_reason);
    check_guarantee(&r);
    let s = stats(&r.log, first_contact(&r.log));
    eprintln!("1000 N/m: rms {:.3} N, {:.2}..{:.2} N", s.rms, s.min, s.max);
    assert!(s.rms <= 0.2, "rms {}", s.rms);
    assert!(s.min >= 4.0 && s.max <= 6.0, "{}..{}", s.min, s.max);
    assert_eq!(s.lost_ms, 0);
    // The estimate is the tissue's dynamic stiffness at the probe frequency (|k + j w b|)
    // in series with the arm's 7300 N/m: about 930 N/m.
    let k = f.unwrap().stiffness_n_m;
    assert!((k - 930.0).abs() < 100.0, "k_hat {k}");
    // The position-only baseline on the same tissue: preloaded to 5 N on the still skin, it
    // loses contact in every breath and peaks near 14 N.
    let preload = ContactSim {
        tissue: kv(1000.0),
        ..ContactSim::default()
    }
    .preload_m(5.0);
    assert!((preload - (0.005 + 5.0 / 7300.0)).abs() < 1e-15);
    let (b, _) = run_on(
        kv(1000.0),
        BREATHING,
        0.0,
        ForceConfig::default(),
        Some(preload),
    );
    let bs = stats(&b.log, first_contact(&b.log));
    eprintln!(
        "baseline: rms {:.2} N, max {:.2} N, contact lost {} ms",
        bs.rms, bs.max, bs.lost_ms
    );
    assert!(
        bs.max > 12.0 && bs.lost_ms > 1000,
        "{} {}",
        bs.max,
        bs.lost_ms
    );
}

#[test]
fn sensor_noise_costs_little() {
    let (r, _) = run_on(kv(1000.0), BREATHING, 0.5, ForceConfig::default(), None);
    check_guarantee(&r);
    let s = stats(&r.log, first_contact(&r.log));
    eprintln!("noise 0.5 N: rms {:.3} N", s.rms);
    assert!(s.rms <= 0.3, "rms {}", s.rms);
    assert_eq!(s.lost_ms, 0);
}

/// The force's swing over the last seconds of a run on the still skin (a sustained
/// oscillation would keep it large).
fn late_swing(log: &[CycleLog]) -> f64 {
    let tail = &log[log.len() - 4000..log.len() - 1500];
    let max = tail.iter().map(|c| c.force_true_n).fold(0.0, f64::max);
    let min = tail
        .iter()
        .map(|c| c.force_true_n)
        .fold(f64::INFINITY, f64::min);
    max - min
}

#[test]
fn soft_and_stiff_tissue_with_the_same_settings() {
    for k in [300.0, 5000.0] {
        let (r, _) = run_on(kv(k), BREATHING, 0.0, ForceConfig::default(), None);
        assert!(r.finished, "{}", r.stop_reason);
        check_guarantee(&r);
        let s = stats(&r.log, first_contact(&r.log));
        eprintln!("{k} N/m: rms {:.3} N, {:.2}..{:.2} N", s.rms, s.min, s.max);
        assert!(
            s.rms <= 0.5 && s.max < 15.0,
            "{k}: rms {} max {}",
            s.rms,
            s.max
        );
        // No sustained oscillation: on the still skin the force settles within +-0.25 N.
        let (still, _) = run_on(kv(k), Surface::Still, 0.0, ForceConfig::default(), None);
        let swing = late_swing(&still.log);
        eprintln!("{k} N/m, still skin: swing {swing:.3} N");
        assert!(swing < 0.5, "{k}: swing {swing}");
    }
}

#[test]
fn contact_lost_and_found_again_and_an_advancing_surface() {
    // The skin retracts 30 mm at 100 mm/s from t = 4 s (still from 4.3 s).
    let retract = Surface::Retract {
        depth_m: 0.03,
        speed_m_s: 0.1,
        at_s: 4.0,
    };
    let (r, _) = run_on(kv(1000.0), retract, 0.0, ForceConfig::default(), None);
    assert!(r.finished, "{}", r.stop_reason);
    check_guarantee(&r);
    let stopped = r.log.iter().position(|c| c.t_s >= 4.3).unwrap();
    let again = stopped
        + r.log[stopped..]
            .iter()
            .position(|c| c.force_true_n >= 4.0)
            .unwrap();
    let after = stats(&r.log, again);
    let dt = r.log[again].t_s - 4.3;
    eprintln!(
        "retract: target again {dt:.2} s after the skin stopped, max {:.2} N",
        after.max
    );
    assert!(dt < 2.0, "{dt}");
    assert!(after.max <= 7.0, "overshoot {}", after.max - 5.0);
    // The skin advances 20 mm at 50 mm/s into the probe: never above the ceiling.
    for k in [1000.0, 5000.0] {
        let advance = Surface::Advance {
            depth_m: 0.02,
            speed_m_s: 0.05,
            at_s: 4.0,
        };
        let (r, _) = run_on(kv(k), advance, 0.0, ForceConfig::default(), None);
        check_guarantee(&r);
        let max = r.log.iter().map(|c| c.force_true_n).fold(0.0, f64::max);
        eprintln!("advance on {k} N/m: max {max:.2} N");
        assert!(max < 15.0, "{k}: {max}");
    }
}

#[test]
fn the_ceiling_stops_along_the_path() {
    // A ceiling just above the target: a surface advancing fast keeps the force above it
    // for more than 50 ms, and the run comes to rest along the path, within the limits.
    let cfg = ForceConfig {
        max_n: 6.0,
        ..ForceConfig::default()
    };
    let advance = Surface::Advance {
        depth_m: 0.03,
        speed_m_s: 0.2,
        at_s: 3.0,
    };
    let (r, f) = run_on(kv(5000.0), advance, 0.0, cfg, None);
    assert!(!r.finished);
    assert_eq!(r.violation_cycles, 0);
    assert!(
        r.stop_reason.contains("above the ceiling"),
        "{}",
        r.stop_reason
    );
    assert_eq!(r.stop_mode, flexpath_rt::control::StopMode::Path);
    assert!(f.unwrap().ceiling_events >= 1);
}

#[test]
fn a_surface_beyond_the_band_stops_with_its_reason() {
    // The skin retracts 60 mm: beyond the band's end at 40 mm.
    let gone = Surface::Retract {
        depth_m: 0.06,
        speed_m_s: 0.1,
        at_s: 3.0,
    };
    let (r, _) = run_on(kv(1000.0), gone, 0.0, ForceConfig::default(), None);
    assert!(!r.finished);
    assert_eq!(r.violation_cycles, 0);
    assert!(
        r.stop_reason.contains("surface out of range"),
        "{}",
        r.stop_reason
    );
}

/// A follower on the plan, fed by hand.
fn follower() -> ForceFollower {
    ForceFollower::new(circle(), ForceConfig::default(), [0.0; 3]).unwrap()
}

fn obs(cycle: u64, force_n: Option<f64>) -> Observation {
    Observation {
        cycle,
        normal: nalgebra::Vector3::new(0.0, 0.0, -1.0),
        offset_m: 0.0,
        // The force acting on the robot: along +z when the probe presses down (-z).
        wrench: force_n.map(|f| [0.0, 0.0, f, 0.0, 0.0, 0.0]),
        normal_force_n: None,
    }
}

#[test]
fn stale_and_non_finite_force_samples_are_counted_and_stop() {
    let mut f = follower();
    for c in 0..50 {
        f.observe(&obs(c, Some(5.0)));
        f.poll((c / 10) as u32, c);
    }
    assert!(f.force_stop().is_none());
    for c in 50..200 {
        f.observe(&obs(c, if c % 2 == 0 { None } else { Some(f64::NAN) }));
        f.poll((c / 10) as u32, c);
    }
    assert_eq!(f.counts().invalid_samples, 150);
    match f.force_stop() {
        Some(ForceStop::Stale { silent_s }) => assert!(silent_s > 0.1),
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_sign_setting_and_the_tare() {
    let mut cfg = ForceConfig::default();
    let f = ForceFollower::new(circle(), cfg, [1.0, 2.0, 3.0]).unwrap();
    let n = nalgebra::Vector3::new(0.0, 0.0, -1.0);
    // Pressing with 5 N: the tissue pushes the robot up (+z), on top of the bias.
    assert!((f.normal_force(&[1.0, 2.0, 8.0, 0.0, 0.0, 0.0], &n) - 5.0).abs() < 1e-12);
    cfg.sign = -1.0;
    let f = ForceFollower::new(circle(), cfg, [0.0; 3]).unwrap();
    assert!((f.normal_force(&[0.0, 0.0, -5.0, 0.0, 0.0, 0.0], &n) - 5.0).abs() < 1e-12);
}

#[test]
fn offsets_stay_within_d_under_any_force() {
    // Forces jumping at random between 0 and 40 N: every offset handed over is inside the band
    // and within d steps of the last.
    let p = circle();
    let mut f = follower();
    let step = p.d_m_per_step();
    let mut last = 0.0;
    let mut x = 12345u64;
    for c in 0..20_000u64 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        f.observe(&obs(c, Some((x % 4000) as f64 / 100.0)));
        if let flexpath_rt::executor::Offset::Metres(y) = f.poll((c / 10) as u32, c) {
            assert!(y >= p.grid.offset_min_m && y <= p.grid.offset_max_m, "{y}");
            assert!((y - last).abs() <= step, "{} > {step}", (y - last).abs());
            last = y;
        }
    }
}

#[test]
fn bad_settings_are_refused_by_name() {
    let p = circle();
    for (cfg, words) in [
        (
            ForceConfig {
                target_n: 15.0,
                ..ForceConfig::default()
            },
            "--force-max",
        ),
        (
            ForceConfig {
                target_n: -1.0,
                ..ForceConfig::default()
            },
            "--force-target",
        ),
        (
            ForceConfig {
                sign: 0.5,
                ..ForceConfig::default()
            },
            "--force-sign",
        ),
        (
            ForceConfig {
                target_n: f64::NAN,
                ..ForceConfig::default()
            },
            "--force-target",
        ),
    ] {
        let e = ForceFollower::new(p, cfg, [0.0; 3])
            .unwrap_err()
            .to_string();
        assert!(e.contains(words), "{e}");
    }
    for (text, words) in [
        ("k=-5", "must be positive"),
        ("k=0", "must be positive"),
        ("b=3", "k= (the stiffness"),
        ("k=1000,b=-1", "damping"),
        ("k=1000,model=x", "model `x`"),
        ("k=nan", "must be positive"),
        ("k=1000,q=1", "unknown key"),
    ] {
        let e = Tissue::parse(text).unwrap_err().to_string();
        assert!(e.contains("--tissue") && e.contains(words), "{text}: {e}");
    }
    for text in [
        "sine:0.01",
        "sine:0.01,0",
        "retract:0.01,-1,0",
        "wobble",
        "still:1",
    ] {
        let e = Surface::parse(text).unwrap_err().to_string();
        assert!(e.contains("--surface"), "{text}: {e}");
    }
}

#[test]
fn tissue_laws() {
    let lin = Tissue::parse("k=1000").unwrap();
    assert_eq!(lin.law, TissueLaw::Linear);
    assert_eq!(lin.force(0.005, 1.0), 5.0);
    assert_eq!(lin.force(-0.001, 1.0), 0.0);
    let kv = Tissue::parse("k=1000,b=10").unwrap();
    assert_eq!(kv.law, TissueLaw::KelvinVoigt);
    assert!((kv.force(0.005, 0.1) - 6.0).abs() < 1e-12);
    // No pull on a fast retraction.
    assert_eq!(kv.force(0.001, -1.0), 0.0);
    let hc = Tissue::parse("k=20000,b=5000,model=hc").unwrap();
    let d: f64 = 0.01;
    assert!((hc.force(d, 0.0) - 20000.0 * d.powf(1.5)).abs() < 1e-9);
    assert!((hc.force(d, 0.1) - (20000.0 + 500.0) * d.powf(1.5)).abs() < 1e-9);
    assert!((hc.depth_for(hc.force(d, 0.0)) - d).abs() < 1e-12);
    // Hunt-Crossley is continuous at contact (no force jump at a moving touch).
    assert!(hc.force(1e-9, 1.0) < 1e-9);
    let s = Surface::parse("sine:0.01,4").unwrap();
    assert!((s.at(1.0) - 0.01).abs() < 1e-12);
    let r = Surface::parse("retract:0.03,0.1,4").unwrap();
    assert_eq!(r.at(3.0), 0.0);
    assert!((r.at(4.1) - 0.01).abs() < 1e-12);
    assert!((r.at(9.0) - 0.03).abs() < 1e-12);
    assert_eq!(r.range(), (0.0, 0.03));
    let a = Surface::parse("advance:0.02,0.05,1").unwrap();
    assert!((a.at(10.0) + 0.02).abs() < 1e-12);
}

#[test]
fn the_simulated_arm_gives_way_in_series_with_the_tissue() {
    // Position only, rigidly preloaded 5 mm into 1000 N/m tissue: with the arm's 7300 N/m in
    // series the force settles at (1/1000 + 1/7300)^-1 * 5 mm = 4.40 N, not 5 N.
    let (r, _) = run_on(
        Tissue::parse("k=1000").unwrap(),
        Surface::Still,
        0.0,
        ForceConfig::default(),
        Some(0.005),
    );
    let mid = r.log.iter().find(|c| c.t_s > 5.0).unwrap();
    let want = 0.005 / (1.0 / 1000.0 + 1.0 / 7300.0);
    assert!(
        (mid.force_true_n - want).abs() < 0.02,
        "{} vs {want}",
        mid.force_true_n
    );
    assert!(
        mid.force_n.is_nan(),
        "no force loop, no measured force in the log"
    );
}

/// The simulated probe on tissue whose force reaches the loop only over UDP, as an external
/// force/torque sensor's would: the robot reports no wrench, and each cycle the tissue's force
/// (plus a sensor offset that the tare removes) goes out as a force datagram.
struct SensorOverUdp<'a> {
    inner: ContactRobot<'a>,
    tx: std::net::UdpSocket,
    to: std::net::SocketAddr,
    seq: u64,
}

impl flexpath_rt::control::RobotIo for SensorOverUdp<'_> {
    type Error = std::convert::Infallible;
    fn read(&mut self) -> Result<flexpath_rt::control::RobotState, Self::Error> {
        let mut s = self.inner.read()?;
        self.seq += 1;
        let f = s.tissue.unwrap().force_n + 0.8;
        let d = flexpath_rt::udp::ForceDatagram {
            seq: self.seq,
            sent_unix_ns: flexpath_rt::udp::unix_now_ns(),
            force_n: f,
        };
        self.tx.send_to(&d.encode(), self.to).unwrap();
        s.wrench = None;
        Ok(s)
    }
    fn write(&mut self, q: &flexpath_core::Joints, finished: bool) -> Result<(), Self::Error> {
        self.inner.write(q, finished)
    }
}

#[test]
fn an_external_sensor_over_udp_drives_the_loop() {
    use flexpath_rt::force::ExternalForce;
    use flexpath_rt::udp::UdpForce;
    let p = circle();
    let model = RobotModel::panda();
    let q0 = p.nodes[p.start as usize].q;
    let sensor = UdpForce::bind("127.0.0.1:0".parse().unwrap(), None).unwrap();
    let to = sensor.local_addr().unwrap();
    let csim = ContactSim {
        tissue: kv(1000.0),
        surface: BREATHING,
        ..ContactSim::default()
    };
    let mut robot = SensorOverUdp {
        inner: ContactRobot::new(&model, &p.path, q0, csim),
        tx: std::net::UdpSocket::bind("127.0.0.1:0").unwrap(),
        to,
        seq: 0,
    };
    // The sensor's own offset in free air: 0.8 N, tared.
    let follower = ForceFollower::new(p, ForceConfig::default(), [0.0; 3])
        .unwrap()
        .with_normal_tare(0.8);
    let mut source = ExternalForce { follower, sensor };
    let exec = ExecOptions::default();
    let (mut comp, interp) = exec.compensator(model.limits(), q0).unwrap();
    let never = AtomicBool::new(false);
    let r = sim::simulate_on(
        p,
        model.limits(),
        comp.as_mut(),
        &mut source,
        &mut robot,
        interp,
        &exec.timing().unwrap(),
        &Default::default(),
        &never,
    )
    .unwrap();
    assert!(r.finished, "{}", r.stop_reason);
    check_guarantee(&r);
    let s = stats(&r.log, first_contact(&r.log));
    let st = source.sensor.stats();
    eprintln!(
        "over UDP: rms {:.3} N, {:.2}..{:.2} N, {st:?}",
        s.rms, s.min, s.max
    );
    assert!(s.rms <= 0.25 && s.lost_ms == 0, "rms {}", s.rms);
    assert!(st.accepted as usize + 100 >= r.log.len(), "{st:?}");
}
