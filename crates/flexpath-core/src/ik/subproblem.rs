//! The Paden-Kahan subproblems that the locked-joint solver ([`super::LockedIk`]) is built
//! from, in the form of IK-Geo (Elias and Wen, "IK-Geo: Unified robot inverse kinematics
//! using subproblem decomposition", Mechanism and Machine Theory 209, 2025; arXiv
//! 2211.05737). Each returns the exact solutions only (an unreachable case gives none), as
//! the planner needs; every function is pure and allocation-free. Axes `k` are unit vectors.
//! Angles come and go as their (cos, sin) pairs ([`Turn`]): a root of [`sp4`] is the phase's
//! pair turned by `(x, sqrt(1 - x^2))`, [`sp1`]'s is its two products normalized, so no
//! subproblem calls `atan2`, `acos` or `sin_cos`, and the rotations that follow are built from
//! the pairs directly.
//!
//! | subproblem | find | solutions |
//! |---|---|---|
//! | [`sp1`] | `theta`: `R(k, theta) p1 = p2` | one, or any `theta` when `p1` lies on the axis |
//! | [`sp4`] | `theta`: `h . R(k, theta) p = d` | `phi +- half`: none, a double root, two, or any |
//! | [`sp3`] | `theta`: `|R(k, theta) p1 - p2| = d` | as [`sp4`] (it is one) |
//! | [`sp2_second`] (subproblem 2) | `(theta1, theta2)`: `R(k1, theta1) p1 = R(k2, theta2) p2` | [`sp4`] for `theta1`, then [`sp1`] |

use nalgebra::{Matrix3, Vector3};

use super::{DOUBLE_ROOT_RAD, TRIG_TOLERANCE};

type V3 = Vector3<f64>;

/// Below this length (m, or for unit vectors dimensionless) a vector's part off an axis counts
/// as zero: the angle about that axis is then free.
pub const DEGENERATE: f64 = 1e-12;

/// `R(k, theta) p` by Rodrigues' formula.
#[inline(always)]
pub fn rotate(k: &V3, theta: f64, p: &V3) -> V3 {
    let (s, c) = theta.sin_cos();
    rotate_sc(k, s, c, p)
}

/// `R(k, theta) p` from `(sin theta, cos theta)`.
#[inline(always)]
pub fn rotate_sc(k: &V3, s: f64, c: f64, p: &V3) -> V3 {
    p * c + k.cross(p) * s + k * (k.dot(p) * (1.0 - c))
}

/// The rotation matrix `R(k, theta)`.
#[inline(always)]
pub fn rot(k: &V3, theta: f64) -> Matrix3<f64> {
    let (s, c) = theta.sin_cos();
    let v = 1.0 - c;
    Matrix3::new(
        k.x * k.x * v + c,
        k.x * k.y * v - k.z * s,
        k.x * k.z * v + k.y * s,
        k.x * k.y * v + k.z * s,
        k.y * k.y * v + c,
        k.y * k.z * v - k.x * s,
        k.x * k.z * v - k.y * s,
        k.y * k.z * v + k.x * s,
        k.z * k.z * v + c,
    )
}

/// An angle as its unit pair `(cos, sin)`. The subproblems hand these on to each other, so
/// the rotations that follow are built without `sin_cos`, and `atan2` is taken only where the
/// angle itself is an answer ([`Turn::angle`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Turn {
    /// `cos theta`.
    pub cos: f64,
    /// `sin theta`.
    pub sin: f64,
}

impl Turn {
    /// The pair of `theta` (radians).
    #[inline]
    pub fn of(theta: f64) -> Self {
        let (sin, cos) = theta.sin_cos();
        Self { cos, sin }
    }

    /// The angle, in `(-pi, pi]`.
    #[inline]
    pub fn angle(self) -> f64 {
        self.sin.atan2(self.cos)
    }

    /// The pair of `-theta`.
    #[inline]
    pub fn inverse(self) -> Self {
        Self {
            cos: self.cos,
            sin: -self.sin,
        }
    }

    /// The pair of `(r cos theta, r sin theta)` for any `r > 0` (not too small to square).
    #[inline(always)]
    pub fn from_scaled(c: f64, s: f64) -> Self {
        let inv = 1.0 / (c * c + s * s).sqrt();
        Self {
            cos: c * inv,
            sin: s * inv,
        }
    }

    /// `R(k, theta) p`.
    #[inline(always)]
    pub fn apply(self, k: &V3, p: &V3) -> V3 {
        rotate_sc(k, self.sin, self.cos, p)
    }
}

/// Subproblem 1: the `theta` that turns `p1` about `k` onto `p2` (in the least-squares sense
/// if their heights along `k` or their distances from it differ); `None` if either lies on
/// the axis (every `theta` then does).
#[inline]
pub fn sp1(k: &V3, p1: &V3, p2: &V3) -> Option<Turn> {
    let a = p1 - k * k.dot(p1);
    let b = p2 - k * k.dot(p2);
    if a.norm_squared() < DEGENERATE * DEGENERATE || b.norm_squared() < DEGENERATE * DEGENERATE {
        return None;
    }
    // Both lie across k, so (a . b, k . (a x b)) is |a| |b| (cos theta, sin theta); |a| |b| is
    // at least 1e-24 here, so its square neither underflows nor (at a robot's scale)
    // overflows.
    Some(Turn::from_scaled(a.dot(&b), k.dot(&a.cross(&b))))
}

/// `cos(DOUBLE_ROOT_RAD / 2)` (its series to the fourth power, exact to rounding at this
/// size): a cosine above it puts the two roots of [`sp4`] within [`DOUBLE_ROOT_RAD`].
const COS_DOUBLE: f64 = {
    let h = 0.5 * DOUBLE_ROOT_RAD;
    1.0 - h * h / 2.0 + h * h * h * h / 24.0
};

/// The roots of [`sp4`]: `theta = phi + half` (the `+` root) and `phi - half` (the `-`
/// root), `half` in `[0, pi]`, as [`Turn`]s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Roots {
    /// No real root: the case is out of reach.
    None,
    /// The two roots are one (within [`DOUBLE_ROOT_RAD`]): `theta = phi` (`half = 0`) or
    /// `phi + pi` (`half = pi`) only.
    Double {
        /// The root.
        root: Turn,
    },
    /// Two distinct roots.
    Two {
        /// The phase `phi`, from the sine and cosine coefficients.
        phase: Turn,
        /// `cos half`, in `(-1, 1)`.
        cos_half: f64,
        /// `sin half`, in `(0, 1]`.
        sin_half: f64,
    },
    /// Every `theta` is a root (the equation does not depend on `theta`).
    Any,
}

impl Roots {
    /// `|sin(theta - phi)|` at either root, `sin(half)`: 0 where the two roots meet (and for
    /// [`Roots::Any`], where the angle is free), 1 for [`Roots::None`].
    #[inline]
    pub fn sin_half(&self) -> f64 {
        match *self {
            Roots::Two { sin_half, .. } => sin_half,
            Roots::Double { .. } | Roots::Any => 0.0,
            Roots::None => 1.0,
        }
    }

    /// The roots, `+` first, with their sign (`true` for `+`); at most two.
    #[inline]
    pub fn each(&self) -> impl Iterator<Item = (Turn, bool)> {
        let (a, b) = match *self {
            Roots::None | Roots::Any => (None, None),
            Roots::Double { root } => (Some((root, true)), None),
            Roots::Two {
                phase: p,
                cos_half: x,
                sin_half: h,
            } => (
                Some((
                    Turn {
                        cos: p.cos * x - p.sin * h,
                        sin: p.sin * x + p.cos * h,
                    },
                    true,
                )),
                Some((
                    Turn {
                        cos: p.cos * x + p.sin * h,
                        sin: p.sin * x - p.cos * h,
                    },
                    false,
                )),
            ),
        };
        a.into_iter().chain(b)
    }
}

/// The coefficients of `h . R(k, theta) p = A cos theta + B sin theta + C`: `(A, B)`.
#[inline(always)]
fn sp4_coefficients(h: &V3, k: &V3, p: &V3) -> (f64, f64) {
    let a = h.dot(&(p - k * k.dot(p)));
    let b = h.dot(&k.cross(p));
    (a, b)
}

/// The phase `phi` of `h . R(k, theta) p = A cos theta + B sin theta + C`, `atan2(B, A)`,
/// and `rho = hypot(A, B)`.
#[inline(always)]
pub fn sp4_phase(h: &V3, k: &V3, p: &V3) -> (f64, f64) {
    let (a, b) = sp4_coefficients(h, k, p);
    (b.atan2(a), a.hypot(b))
}

/// Subproblem 4: every `theta` with `h . R(k, theta) p = d`.
///
/// `h . R(k, theta) p = rho cos(theta - phi) + (k . p)(h . k)`, so `theta = phi +- acos(x)`
/// with `x = (d - (k . p)(h . k)) / rho`; `|x|` up to `1 +` [`TRIG_TOLERANCE`] counts as 1.
#[inline]
pub fn sp4(h: &V3, k: &V3, p: &V3, d: f64) -> Roots {
    sp4_slack(h, k, p, d, TRIG_TOLERANCE)
}

/// [`sp4`] with `|x|` up to `1 + slack` counting as 1 (a double root): the seeds of a solver
/// that refines a nearby arm's solutions, where a target just out of the copy's reach is
/// still in the arm's.
#[inline]
pub fn sp4_slack(h: &V3, k: &V3, p: &V3, d: f64, slack: f64) -> Roots {
    let (a, b) = sp4_coefficients(h, k, p);
    let rho = (a * a + b * b).sqrt();
    let c = d - k.dot(p) * h.dot(k);
    if rho < DEGENERATE {
        return if c.abs() < DEGENERATE {
            Roots::Any
        } else {
            Roots::None
        };
    }
    let inv = 1.0 / rho;
    let x = c * inv;
    if x.abs() > 1.0 + slack {
        return Roots::None;
    }
    let x = x.clamp(-1.0, 1.0);
    let phase = Turn {
        cos: a * inv,
        sin: b * inv,
    };
    // The roots phi + half and phi - half are 2 half apart (2 (pi - half) across pi); half
    // below DOUBLE_ROOT_RAD / 2 is x above its cosine.
    if x > COS_DOUBLE {
        Roots::Double { root: phase }
    } else if x < -COS_DOUBLE {
        Roots::Double {
            root: Turn {
                cos: -phase.cos,
                sin: -phase.sin,
            },
        }
    } else {
        Roots::Two {
            phase,
            cos_half: x,
            sin_half: ((1.0 - x) * (1.0 + x)).sqrt(),
        }
    }
}

/// Subproblem 3: every `theta` with `|R(k, theta) p1 - p2| = d`, as [`sp4`]
/// (`p2 . R(k, theta) p1 = (|p1|^2 + |p2|^2 - d^2) / 2`).
#[inline]
pub fn sp3(k: &V3, p1: &V3, p2: &V3, d: f64) -> Roots {
    sp3_slack(k, p1, p2, d, TRIG_TOLERANCE)
}

/// [`sp3`] with the slack of [`sp4_slack`].
#[inline]
pub fn sp3_slack(k: &V3, p1: &V3, p2: &V3, d: f64, slack: f64) -> Roots {
    sp4_slack(
        p2,
        k,
        p1,
        0.5 * (p1.norm_squared() + p2.norm_squared() - d * d),
        slack,
    )
}

/// Subproblem 2 for one root of `theta1`: given `theta1` from
/// `sp4(k2, k1, p1, k2 . p2)`, the `theta2` with `R(k2, theta2) p2 = R(k1, theta1) p1`
/// (`None` if `p2` lies on `k2`).
#[inline]
pub fn sp2_second(k1: &V3, p1: &V3, k2: &V3, p2: &V3, theta1: Turn) -> Option<Turn> {
    sp1(k2, p2, &theta1.apply(k1, p1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(x: f64, y: f64, z: f64) -> V3 {
        V3::new(x, y, z).normalize()
    }

    #[test]
    fn rot_matches_rotate() {
        let k = unit(0.3, -0.5, 0.8);
        let p = V3::new(0.2, 0.7, -0.4);
        for theta in [-2.9, -0.4, 0.0, 1.3, 3.1] {
            assert!((rot(&k, theta) * p - rotate(&k, theta, &p)).norm() < 1e-15);
            let nk = nalgebra::Unit::new_normalize(k);
            let r = nalgebra::Rotation3::from_axis_angle(&nk, theta);
            assert!((r.matrix() - rot(&k, theta)).norm() < 1e-15);
        }
    }

    #[test]
    fn sp1_recovers_the_angle_and_says_when_it_is_free() {
        let k = unit(1.0, 2.0, -0.5);
        let p1 = V3::new(0.4, -0.1, 0.9);
        for theta in [-3.0, -1.0, 0.2, 2.5] {
            let got = sp1(&k, &p1, &rotate(&k, theta, &p1)).unwrap();
            assert!((got.angle() - theta).abs() < 1e-13, "{got:?} {theta}");
            assert!((got.cos.hypot(got.sin) - 1.0).abs() < 1e-15, "{got:?}");
        }
        assert_eq!(sp1(&k, &(k * 0.7), &(k * 0.7)), None);
    }

    #[test]
    fn sp4_and_sp3_find_both_roots_or_none() {
        let (h, k, p) = (
            unit(0.2, 0.9, 0.1),
            unit(-0.6, 0.1, 0.7),
            V3::new(0.3, 0.5, -0.2),
        );
        for theta in [-2.0, -0.3, 0.9, 2.8] {
            let d = h.dot(&rotate(&k, theta, &p));
            let roots = sp4(&h, &k, &p, d);
            assert!(matches!(roots, Roots::Two { .. }), "{roots:?}");
            let mut found = false;
            for (t, _) in roots.each() {
                assert!((t.cos.hypot(t.sin) - 1.0).abs() < 1e-15, "{t:?}");
                assert!((h.dot(&t.apply(&k, &p)) - d).abs() < 1e-14);
                assert!((h.dot(&rotate(&k, t.angle(), &p)) - d).abs() < 1e-14);
                let t = t.angle();
                found |= (t - theta).sin().abs() < 1e-12 && (t - theta).cos() > 0.0;
            }
            assert!(found, "{theta}: {roots:?}");
        }
        assert_eq!(sp4(&h, &k, &p, 10.0), Roots::None);
        // Distance: both roots at the right distance.
        let p2 = V3::new(0.1, -0.2, 0.3);
        let d = (rotate(&k, 1.1, &p) - p2).norm();
        let roots = sp3(&k, &p, &p2, d);
        assert_eq!(roots.each().count(), 2);
        for (t, _) in roots.each() {
            assert!(((t.apply(&k, &p) - p2).norm() - d).abs() < 1e-14);
        }
        // The roots' signs: the + root is phi + half.
        let (phi, _) = sp4_phase(&h, &k, &p);
        let d = h.dot(&rotate(&k, 0.4, &p));
        let mut signs = 0;
        for (t, plus) in sp4(&h, &k, &p, d).each() {
            assert_eq!((t.angle() - phi).sin() > 0.0, plus, "{t:?}");
            signs += 1;
        }
        assert_eq!(signs, 2);
        // A double root, on either side of the phase.
        let rho = sp4_phase(&h, &k, &p).1;
        let top = k.dot(&p) * h.dot(&k);
        for (x, want) in [
            (1.0 - 1e-15, phi),
            (-1.0 + 1e-15, phi + std::f64::consts::PI),
        ] {
            match sp4(&h, &k, &p, top + x * rho) {
                Roots::Double { root } => {
                    assert!((root.angle() - want).sin().abs() < 1e-7, "{root:?}");
                    assert!((root.angle() - want).cos() > 0.0, "{root:?}");
                }
                other => panic!("{x}: {other:?}"),
            }
        }
    }

    #[test]
    fn sp2_solves_two_rotations() {
        let (k1, k2) = (unit(0.0, 0.0, 1.0), unit(0.0, 1.0, 0.2));
        let p2 = V3::new(0.3, 0.1, -0.5);
        let (t1, t2) = (0.7, -1.9);
        // R(k1, t1) p1 = R(k2, t2) p2 for p1 = R(k1, -t1) R(k2, t2) p2.
        let p1 = rotate(&k1, -t1, &rotate(&k2, t2, &p2));
        let roots = sp4(&k2, &k1, &p1, k2.dot(&p2));
        let mut found = false;
        for (a, _) in roots.each() {
            let b = sp2_second(&k1, &p1, &k2, &p2, a).unwrap();
            assert!((a.apply(&k1, &p1) - b.apply(&k2, &p2)).norm() < 1e-14);
            found |= (a.angle() - t1).abs() < 1e-12 && (b.angle() - t2).abs() < 1e-12;
        }
        assert!(found);
    }
}
