//! The per-cycle call of the 1 kHz loop: executor step plus compensation.
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use flexpath_core::path::Path;
use flexpath_core::plan::{plan, GridSpec, NoProgress, PlanConfig};
use flexpath_core::RobotModel;
use flexpath_rt::compensation::{
    Compensator, PaperCompensator, RuckigCompensator, TRACKING_HORIZON_S,
};
use flexpath_rt::executor::{Executor, Interpolation, Offset};
use flexpath_rt::offsets;
use std::hint::black_box;

fn cycle(c: &mut Criterion) {
    let model = RobotModel::panda();
    let path = Path::paper_circle(10.0, 0.01).unwrap();
    let cfg = PlanConfig {
        grid: GridSpec {
            param_samples: 720,
            ..GridSpec::default()
        },
        ..PlanConfig::default()
    };
    let p = plan(&model, &path, &cfg, &mut NoProgress).unwrap().0;
    let q0 = p.nodes[p.start as usize].q;
    let manifold = Interpolation::Manifold {
        q7_time_constant_s: 0.15,
    };
    // The paper's own (joint interpolation, Algorithm 2) under random index steps, and the
    // defaults of `flexpath simulate` (manifold interpolation, an IK per cycle) under breathing
    // and under a random walk of 0.2 mm per step (where Ruckig runs on most cycles).
    let cases = [
        (
            "paper, joint, random steps",
            "paper",
            Interpolation::Joint,
            offsets::random(&p, p.d, 1),
        ),
        (
            "paper, manifold, breathing",
            "paper",
            manifold,
            offsets::sine(&p, 0.01, 4.0),
        ),
        (
            "paper, manifold, random walk",
            "paper",
            manifold,
            offsets::random_metres(&p, 2e-4, 1),
        ),
        (
            "ruckig, manifold, breathing",
            "ruckig",
            manifold,
            offsets::sine(&p, 0.01, 4.0),
        ),
        (
            "ruckig, manifold, random walk",
            "ruckig",
            manifold,
            offsets::random_metres(&p, 2e-4, 1),
        ),
    ];
    for (label, name, interpolation, seq) in cases {
        // Built once (construction scans the plan); restarts clone it.
        let template = Executor::with_interpolation(&p, interpolation).unwrap();
        let mut exec = template.clone();
        let manifold = matches!(interpolation, Interpolation::Manifold { .. });
        let mut comp: Box<dyn Compensator> = match name {
            "paper" if manifold => {
                Box::new(PaperCompensator::new(model.limits(), q0).tracking(TRACKING_HORIZON_S))
            }
            "paper" => Box::new(PaperCompensator::new(model.limits(), q0)),
            _ => Box::new(RuckigCompensator::new(model.limits(), q0)),
        };
        c.bench_function(&format!("cycle {label} (executor + compensation)"), |b| {
            b.iter(|| {
                let point = exec.point() as usize;
                let tick = exec.step(seq.get(point).copied().unwrap_or(Offset::Missing));
                if tick.finished {
                    // Start over so every measured cycle is a moving one.
                    exec = template.clone();
                    comp.reset_at_rest(q0);
                }
                black_box(comp.update(&tick).ok())
            })
        });
    }
}

/// The live-offset receive path per cycle: an empty socket, and one datagram waiting.
fn udp(c: &mut Criterion) {
    use flexpath_rt::control::OffsetSource;
    use flexpath_rt::udp::{Datagram, UdpOffsets};
    let mut rx = UdpOffsets::bind("127.0.0.1:0".parse().unwrap(), None).unwrap();
    let addr = rx.local_addr().unwrap();
    let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    c.bench_function("udp poll, nothing arrived", |b| {
        b.iter(|| black_box(rx.poll(0, 0)))
    });
    let mut seq = 0u64;
    c.bench_function("udp poll, one datagram (send included)", |b| {
        b.iter(|| {
            seq += 1;
            let d = Datagram {
                seq,
                sent_unix_ns: 0,
                offset: Offset::Metres(0.001),
            };
            tx.send_to(&d.encode(), addr).unwrap();
            black_box(rx.poll(0, seq))
        })
    });
}

/// One datagram through the receiver's checks (no socket): open, and authenticated with a
/// valid or a forged tag. The difference is what `--key` costs per datagram.
fn udp_auth(c: &mut Criterion) {
    use flexpath_rt::udp::{unix_now_ns, Datagram, Key, UdpOffsets};
    let addr = "127.0.0.1:0".parse().unwrap();
    let key = Key::from_bytes(&[0x5a; 32]);
    let mut open = UdpOffsets::bind(addr, Some(std::time::Duration::from_secs(3600)))
        .unwrap()
        .hold_newest();
    let mut authed =
        UdpOffsets::bind_authenticated(addr, key.clone(), std::time::Duration::from_secs(3600))
            .unwrap()
            .hold_newest();
    let now = unix_now_ns();
    let body = |seq: u64| {
        Datagram {
            seq,
            sent_unix_ns: now,
            offset: Offset::Metres(0.001),
        }
        .encode()
    };
    let mut seq = 0u64;
    c.bench_function("udp datagram checked, no key", |b| {
        b.iter(|| {
            seq += 1;
            open.take(black_box(&body(seq)), seq);
        })
    });
    // Sealed outside the timed loop (the sender's cost is not the receiver's); past the
    // 100 000th the sequence numbers repeat, dropped after the same tag check.
    let sealed: Vec<_> = (1..=100_000u64).map(|s| key.seal(&body(s))).collect();
    let mut i = 0usize;
    c.bench_function("udp datagram checked, key (valid tag)", |b| {
        b.iter(|| {
            authed.take(black_box(&sealed[i % sealed.len()]), i as u64);
            i += 1;
        })
    });
    let mut forged = key.seal(&body(u64::MAX));
    forged[40] ^= 1;
    c.bench_function("udp datagram checked, key (forged tag)", |b| {
        b.iter(|| authed.take(black_box(&forged), 0))
    });
    c.bench_function("udp datagram sealed (sender)", |b| {
        b.iter(|| black_box(key.seal(black_box(&body(7)))))
    });
}

/// Force following's share of a cycle: the follower shown one wrench (a spring's force on a
/// breathing skin) and polled, with an update of the law at every tenth cycle (a sampling
/// point every 10 ms), as in the loop.
fn force(c: &mut Criterion) {
    use flexpath_rt::control::OffsetSource;
    use flexpath_rt::force::{ForceConfig, ForceFollower, Observation};
    let model = RobotModel::panda();
    let path = Path::paper_circle(10.0, 0.01).unwrap();
    let p = plan(&model, &path, &PlanConfig::default(), &mut NoProgress)
        .unwrap()
        .0;
    let mut f = ForceFollower::new(&p, ForceConfig::default(), [0.0; 3]).unwrap();
    let normal = nalgebra::Vector3::new(0.0, 0.0, -1.0);
    let mut cycle = 0u64;
    let mut y = 0.0f64;
    c.bench_function(
        "force follower, observe + poll (law every 10th cycle)",
        |b| {
            b.iter(|| {
                cycle += 1;
                let skin = 0.01 * (cycle as f64 * 0.001 * std::f64::consts::FRAC_PI_2).sin();
                let force = 1000.0 * (y - skin).max(0.0);
                f.observe(&Observation {
                    cycle,
                    normal,
                    offset_m: y,
                    wrench: Some([0.0, 0.0, force, 0.0, 0.0, 0.0]),
                    normal_force_n: None,
                });
                if let Offset::Metres(v) = f.poll((cycle / 10) as u32, cycle) {
                    y = v;
                }
                black_box(y)
            })
        },
    );
}

criterion_group!(benches, cycle, udp, udp_auth, force);
criterion_main!(benches);
