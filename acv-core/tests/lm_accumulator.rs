//! The accumulator's normal equations equal the textbook `JᵀJ`, `Jᵀr` built from the stacked
//! Jacobian, for scalar and 2-row blocks, with and without the Huber weights.

use acv_core::lm::{Accumulator, Loss};
use nalgebra::{SMatrix, SVector};
use rand::{Rng, SeedableRng};

#[test]
fn accumulator_matches_stacked_normal_equations() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for loss in [Loss::Squared, Loss::Huber { delta: 0.7 }] {
        let mut acc1 = Accumulator::<5>::new(true, loss);
        let mut acc2 = Accumulator::<5>::new(true, loss);
        let mut jtj = SMatrix::<f64, 5, 5>::zeros();
        let mut jtr = SVector::<f64, 5>::zeros();
        for _ in 0..40 {
            let r = SVector::<f64, 2>::from_fn(|_, _| rng.random_range(-2.0..2.0));
            let j = SMatrix::<f64, 2, 5>::from_fn(|_, _| rng.random_range(-3.0..3.0));
            let w = match loss {
                Loss::Squared => 1.0,
                Loss::Huber { delta } => {
                    if r.norm() <= delta {
                        1.0
                    } else {
                        delta / r.norm()
                    }
                }
            };
            jtj += j.transpose() * j * w;
            jtr += j.transpose() * r * w;
            acc2.push(&r, &j);
            // The same residuals as scalar blocks (Huber then acts per scalar, so only compare
            // scalar blocks under least squares).
            for m in 0..2 {
                acc1.push(
                    &SVector::<f64, 1>::new(r[m]),
                    &SMatrix::<f64, 1, 5>::from_fn(|_, c| j[(m, c)]),
                );
            }
        }
        let close = |a: &SMatrix<f64, 5, 5>, b: &SMatrix<f64, 5, 5>| (a - b).amax() <= 1e-12 * b.amax();
        // `jtj()` is only complete after the solver mirrors it; use normal_equations-style access
        // through a symmetric check of the upper triangle.
        let upper =
            |m: &SMatrix<f64, 5, 5>| SMatrix::<f64, 5, 5>::from_fn(|a, b| if a <= b { m[(a, b)] } else { m[(b, a)] });
        assert!(close(&upper(acc2.jtj()), &jtj), "{loss:?}");
        assert!((acc2.jtr() - jtr).amax() <= 1e-12 * jtr.amax());
        if loss == Loss::Squared {
            assert!(close(&upper(acc1.jtj()), &jtj));
        }
    }
}

/// `normal_equations` returns the complete symmetric `JᵀJ` (both triangles), as covariance code
/// reads it whole.
#[test]
fn normal_equations_are_complete_and_symmetric() {
    use acv_core::lm::{InvalidState, Problem, normal_equations};
    struct Lin(SMatrix<f64, 6, 3>);
    impl Problem<3> for Lin {
        type State = SVector<f64, 3>;
        fn evaluate(&self, x: &SVector<f64, 3>, acc: &mut Accumulator<3>) -> Result<(), InvalidState> {
            for k in 0..3 {
                let j = self.0.fixed_view::<2, 3>(2 * k, 0).into_owned();
                acc.push(&(j * x), &j);
            }
            Ok(())
        }
        fn retract(&self, x: &SVector<f64, 3>, d: &SVector<f64, 3>) -> SVector<f64, 3> {
            x + d
        }
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    let a = SMatrix::<f64, 6, 3>::from_fn(|_, _| rng.random_range(-1.0..1.0));
    let acc = normal_equations(&Lin(a), &SVector::<f64, 3>::new(0.3, -0.2, 0.1), Loss::Squared).unwrap();
    let want = a.transpose() * a;
    assert!((acc.jtj() - want).amax() <= 1e-14, "{} vs {}", acc.jtj(), want);
}
