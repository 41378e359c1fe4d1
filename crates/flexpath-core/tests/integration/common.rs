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
