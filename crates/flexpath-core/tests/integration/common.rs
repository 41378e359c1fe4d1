use flexpath_core::{Joints, RobotModel};
use rand::{rngs::StdRng, Rng, SeedableRng};

pub(crate) fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

/// A configuration uniform in the joint limits.
pub(crate) fn random_q(model: &RobotModel, rng: &mut StdRng) -> Joints {
    model
        .limits()
        .from_unit(&std::array::from_fn(|_| rng.random()))
}

/// Number of random configurations for the large sweeps: 100 000 in release builds (the
/// README's test command), 5 000 in unoptimized builds so a plain `cargo test` stays quick.
pub(crate) fn sweep_size() -> usize {
    if cfg!(debug_assertions) {
        5_000
    } else {
        100_000
    }
}

pub(crate) fn max_abs_diff(a: &Joints, b: &Joints) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// The first `points` sampling points of the paper circle (at `speed` times its pace) as a path
/// of their own.
pub(crate) fn short_path(points: usize, dt: f64, speed: f64) -> flexpath_core::path::Path {
    let full = flexpath_core::path::Path::paper_circle(10.0 / speed, dt).unwrap();
    let p = &full.points()[..points];
    let t: Vec<f64> = p.iter().map(|x| x.t_s).collect();
    let pos: Vec<[f64; 3]> = p
        .iter()
        .map(|x| x.base_from_target.translation.vector.into())
        .collect();
    let quat: Vec<[f64; 4]> = p
        .iter()
        .map(|x| {
            let q = nalgebra::UnitQuaternion::from_rotation_matrix(&x.base_from_target.rotation);
            [q.w, q.i, q.j, q.k]
        })
        .collect();
    flexpath_core::path::Path::from_rows(&t, &pos, &quat, None).unwrap()
}
