//! A fixed-size Levenberg–Marquardt solver.
//!
//! The parameter count `N` is a const generic, so the normal equations live on the stack
//! (`N × N`) and no storage grows with the number of residuals: a [`Problem`] streams its
//! residual blocks into an [`Accumulator`], which folds them into `JᵀJ`, `Jᵀr` and the cost on the
//! fly. The state may live on a manifold (a pose): the problem supplies the retraction that
//! applies a step.
//!
//! Damping is Marquardt's scaled form, `(JᵀJ + λ · diag(JᵀJ)) δ = -Jᵀr`, which makes the steps
//! invariant to the units of the parameters; `λ` follows Nielsen's gain-ratio rule. The work is
//! bounded: at most [`LmOptions::max_iterations`] accepted steps and
//! [`LmOptions::max_rejections`] rejected trial steps per iteration.
//!
//! An optional Huber loss (on the norm of each residual block, by iteratively reweighted least
//! squares) limits the pull of outliers.

use nalgebra::{SMatrix, SVector};

use crate::math::{abs, sqrt};

/// Robust loss applied to each residual block's Euclidean norm `s = ‖r‖`.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Loss {
    /// Ordinary least squares, `ρ(s) = s²`.
    Squared,
    /// Huber: quadratic up to `delta`, linear beyond (`ρ(s) = 2 δ s - δ²`). `delta` is in the
    /// units of the (whitened) residuals.
    Huber {
        /// Threshold between the quadratic and the linear part.
        delta: f64,
    },
}

impl Loss {
    /// `(ρ(s), w)` for a block with `s² = ‖r‖²`: the loss and the IRLS weight `ρ'(s) / (2 s)`
    /// (1 in the quadratic part) that multiplies the block's `JᵀJ` and `Jᵀr`.
    #[inline]
    pub fn rho_weight(self, s2: f64) -> (f64, f64) {
        match self {
            Loss::Squared => (s2, 1.0),
            Loss::Huber { delta } => {
                if s2 <= delta * delta {
                    (s2, 1.0)
                } else {
                    let s = sqrt(s2);
                    (2.0 * delta * s - delta * delta, delta / s)
                }
            }
        }
    }
}

/// Why the solver stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Termination {
    /// The gradient `‖Jᵀr‖∞` fell below `gradient_tol`: a stationary point.
    Gradient,
    /// The accepted step fell below `step_tol` (in the problem's parameter units).
    Step,
    /// The cost fell below `cost_abs_tol`, or its relative decrease below `cost_rel_tol`.
    Cost,
    /// `max_iterations` accepted steps were taken without meeting a convergence test.
    IterationLimit,
    /// The residuals or Jacobian at the start point were NaN or infinite, or the problem
    /// refused the start point.
    NonFinite,
    /// No damping within the allowed range made the normal equations solvable or the cost
    /// decrease: the problem is singular (or the start is at a point the problem rejects all
    /// around).
    Singular,
}

impl Termination {
    /// True for the three convergence tests.
    pub fn converged(self) -> bool {
        matches!(self, Termination::Gradient | Termination::Step | Termination::Cost)
    }
}

/// Solver settings. The defaults suit whitened residuals (unit variance) and parameters in
/// radians and millimetres.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LmOptions {
    /// Cap on accepted iterations.
    pub max_iterations: u32,
    /// Cap on consecutive rejected trial steps within one iteration.
    pub max_rejections: u32,
    /// Initial damping `λ`.
    pub initial_lambda: f64,
    /// Largest damping before giving up as [`Termination::Singular`].
    pub max_lambda: f64,
    /// Gradient test on `‖Jᵀr‖∞`.
    pub gradient_tol: f64,
    /// Step test on [`Problem::step_size`] (by default `‖δ‖∞`).
    pub step_tol: f64,
    /// Absolute cost test.
    pub cost_abs_tol: f64,
    /// Relative cost-decrease test, also applied to the decrease the Gauss–Newton model still
    /// promises. The cost of a whitened problem is only known to about 1e-13 relative (rounding
    /// of the residuals), and a promised decrease `Δc` means the optimum is `√(2 Δc)` standard
    /// uncertainties away, so 1e-10 stops within 1e-4 σ of the optimum for any realistic cost.
    pub cost_rel_tol: f64,
    /// Robust loss.
    pub loss: Loss,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            max_iterations: 50,
            max_rejections: 12,
            initial_lambda: 1e-4,
            max_lambda: 1e16,
            gradient_tol: 1e-10,
            step_tol: 1e-12,
            cost_abs_tol: 1e-28,
            cost_rel_tol: 1e-10,
            loss: Loss::Squared,
        }
    }
}

/// Marker error: the problem cannot be evaluated at this state (e.g. a point moved behind the
/// camera). A trial step there is rejected; at the start point the solve ends with
/// [`Termination::NonFinite`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct InvalidState;

impl core::fmt::Display for InvalidState {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("the problem cannot be evaluated at this state")
    }
}

impl core::error::Error for InvalidState {}

/// Streams residual blocks into the normal equations.
#[derive(Clone, Copy, Debug)]
pub struct Accumulator<const N: usize> {
    jtj: SMatrix<f64, N, N>,
    jtr: SVector<f64, N>,
    cost: f64,
    sum_squares: f64,
    blocks: usize,
    residuals: usize,
    want_jacobian: bool,
    loss: Loss,
}

impl<const N: usize> Accumulator<N> {
    /// An empty accumulator.
    pub fn new(want_jacobian: bool, loss: Loss) -> Self {
        Accumulator {
            jtj: SMatrix::zeros(),
            jtr: SVector::zeros(),
            cost: 0.0,
            sum_squares: 0.0,
            blocks: 0,
            residuals: 0,
            want_jacobian,
            loss,
        }
    }

    /// Whether the Jacobian is wanted in this pass (if not, pass anything as `j`; only the
    /// residuals are used). Problems skip the Jacobian work when this is false.
    #[inline]
    pub fn want_jacobian(&self) -> bool {
        self.want_jacobian
    }

    /// Add one residual block `r` (`M` residuals) with its Jacobian `j` (`M × N`).
    #[inline]
    pub fn push<const M: usize>(&mut self, r: &SVector<f64, M>, j: &SMatrix<f64, M, N>) {
        let s2 = r.norm_squared();
        let (rho, w) = self.loss.rho_weight(s2);
        self.cost += 0.5 * rho;
        self.sum_squares += s2;
        self.blocks += 1;
        self.residuals += M;
        if self.want_jacobian {
            // Upper triangle only (mirrored once per evaluation by `mirror`): half the work of
            // the rank-M update, which dominates problems with many residuals.
            for a in 0..N {
                let mut g = 0.0;
                for m in 0..M {
                    g += j[(m, a)] * r[m];
                }
                self.jtr[a] += w * g;
                for b in a..N {
                    let mut h = 0.0;
                    for m in 0..M {
                        h += j[(m, a)] * j[(m, b)];
                    }
                    self.jtj[(a, b)] += w * h;
                }
            }
        }
    }

    /// Copy the accumulated upper triangle of `JᵀJ` to the lower one.
    fn mirror(&mut self) {
        for a in 0..N {
            for b in 0..a {
                self.jtj[(a, b)] = self.jtj[(b, a)];
            }
        }
    }

    /// Add one residual block without a Jacobian (cost-only passes).
    #[inline]
    pub fn push_residual<const M: usize>(&mut self, r: &SVector<f64, M>) {
        debug_assert!(!self.want_jacobian);
        let s2 = r.norm_squared();
        let rho = match self.loss {
            Loss::Squared => s2,
            Loss::Huber { delta } => {
                if s2 <= delta * delta {
                    s2
                } else {
                    2.0 * delta * sqrt(s2) - delta * delta
                }
            }
        };
        self.cost += 0.5 * rho;
        self.sum_squares += s2;
        self.blocks += 1;
        self.residuals += M;
    }

    /// Add the sums of blocks that a problem accumulated itself (a hand-fused loop): `jtj_upper`
    /// is the upper triangle of their `JᵀWJ` (the strict lower triangle is ignored), `jtr` their
    /// `JᵀWr`, `cost` their `0.5 Σ ρ`, `sum_squares` their `Σ ‖r‖²`; `blocks` blocks of `m`
    /// residuals each. Use [`Loss::rho_weight`] for `ρ` and the weights. The Jacobian sums are
    /// ignored when the Jacobian is not wanted.
    #[inline]
    pub fn add_sums(
        &mut self,
        jtj_upper: &SMatrix<f64, N, N>,
        jtr: &SVector<f64, N>,
        cost: f64,
        sum_squares: f64,
        blocks: usize,
        m: usize,
    ) {
        self.cost += cost;
        self.sum_squares += sum_squares;
        self.blocks += blocks;
        self.residuals += blocks * m;
        if self.want_jacobian {
            for a in 0..N {
                self.jtr[a] += jtr[a];
                for b in a..N {
                    self.jtj[(a, b)] += jtj_upper[(a, b)];
                }
            }
        }
    }

    /// The loss the blocks are weighted with.
    #[inline]
    pub fn loss(&self) -> Loss {
        self.loss
    }

    /// `0.5 · Σ ρ(‖r_b‖)`.
    pub fn cost(&self) -> f64 {
        self.cost
    }
    /// `Σ ‖r_b‖²` without the robust loss (the plain `χ²` of whitened residuals).
    pub fn sum_squares(&self) -> f64 {
        self.sum_squares
    }
    /// `JᵀWJ` (Gauss–Newton approximation of the Hessian of the cost).
    pub fn jtj(&self) -> &SMatrix<f64, N, N> {
        &self.jtj
    }
    /// `JᵀWr` (gradient of the cost).
    pub fn jtr(&self) -> &SVector<f64, N> {
        &self.jtr
    }
    /// Number of scalar residuals pushed.
    pub fn residual_count(&self) -> usize {
        self.residuals
    }
    /// Number of residual blocks pushed.
    pub fn block_count(&self) -> usize {
        self.blocks
    }
}

/// A least-squares problem with `N` parameters.
pub trait Problem<const N: usize> {
    /// The state being estimated (a vector, a pose, …).
    type State: Copy;

    /// Push every residual block at `state` into `acc` (with Jacobian rows when
    /// `acc.want_jacobian()`), or refuse the state.
    fn evaluate(&self, state: &Self::State, acc: &mut Accumulator<N>) -> Result<(), InvalidState>;

    /// Apply the step `delta` to `state`.
    fn retract(&self, state: &Self::State, delta: &SVector<f64, N>) -> Self::State;

    /// The size of a step for the step test, relative to the state where that makes sense
    /// (a translation step of 1e-12 mm is below rounding at 20 m). Default: `‖δ‖∞`.
    fn step_size(&self, state: &Self::State, delta: &SVector<f64, N>) -> f64 {
        let _ = state;
        delta.amax()
    }

    /// Whether the solver evaluates trial steps with the Jacobian. If the Jacobian costs little
    /// more than the residuals, `true` saves a pass per iteration: an accepted trial's normal
    /// equations are used as they are instead of being evaluated again. Default `false` (trials
    /// are evaluated cost-only, the Jacobian only at accepted states).
    fn jacobian_in_trials(&self) -> bool {
        false
    }
}

/// What the solver returns.
#[derive(Clone, Copy, Debug)]
pub struct Report<S, const N: usize> {
    /// The final state (the start if nothing was accepted).
    pub state: S,
    /// Cost `0.5 Σ ρ` at `state`.
    pub cost: f64,
    /// Accepted iterations.
    pub iterations: u32,
    /// Problem evaluations (with and without Jacobian).
    pub evaluations: u32,
    /// Why it stopped.
    pub termination: Termination,
    /// The normal equations at `state`, exactly as [`normal_equations`] would return them
    /// (`JᵀJ` complete and symmetric); `None` when the start could not be evaluated.
    pub normal: Option<Accumulator<N>>,
}

fn finite_system<const N: usize>(acc: &Accumulator<N>) -> bool {
    acc.cost.is_finite() && acc.jtr.iter().all(|x| x.is_finite()) && acc.jtj.iter().all(|x| x.is_finite())
}

/// Minimise the problem's cost from `start`.
pub fn solve<P: Problem<N>, const N: usize>(problem: &P, start: P::State, opts: &LmOptions) -> Report<P::State, N> {
    let mut state = start;
    let mut evaluations = 1u32;
    let mut acc = Accumulator::<N>::new(true, opts.loss);
    let report = |state, acc: &Accumulator<N>, evaluations, iterations, termination| Report {
        state,
        cost: acc.cost,
        iterations,
        evaluations,
        termination,
        normal: Some(*acc),
    };
    if problem.evaluate(&state, &mut acc).is_err() || !finite_system(&acc) {
        return Report {
            state,
            cost: f64::INFINITY,
            iterations: 0,
            evaluations,
            termination: Termination::NonFinite,
            normal: None,
        };
    }
    acc.mirror();
    let trial_jacobian = problem.jacobian_in_trials();
    let mut lambda = opts.initial_lambda;
    let mut nu = 2.0;
    let mut iterations = 0u32;
    loop {
        let cost = acc.cost;
        if cost <= opts.cost_abs_tol {
            return report(state, &acc, evaluations, iterations, Termination::Cost);
        }
        let g = acc.jtr;
        if g.amax() <= opts.gradient_tol {
            return report(state, &acc, evaluations, iterations, Termination::Gradient);
        }
        if iterations >= opts.max_iterations {
            return report(state, &acc, evaluations, iterations, Termination::IterationLimit);
        }
        // Best decrease the quadratic model promises (Gauss–Newton step, negligible damping):
        // when even that is below rounding of the cost, we are at the minimum.
        {
            let mut a = acc.jtj;
            let mut amax = 0.0f64;
            for i in 0..N {
                amax = amax.max(a[(i, i)]);
            }
            for i in 0..N {
                a[(i, i)] += 1e-12 * amax;
            }
            if let Some(ch) = a.cholesky() {
                let gn = ch.solve(&g);
                let promised = 0.5 * g.dot(&gn);
                if promised.is_finite() && promised <= opts.cost_rel_tol * cost {
                    return report(state, &acc, evaluations, iterations, Termination::Cost);
                }
            }
        }
        // Scale for the damping: diag(JᵀJ), floored so that a zero column still gets damped.
        let mut diag = SVector::<f64, N>::zeros();
        let mut dmax = 0.0f64;
        for i in 0..N {
            let d = acc.jtj[(i, i)];
            if d > dmax {
                dmax = d;
            }
        }
        let floor = if dmax > 0.0 { dmax * 1e-15 } else { 1.0 };
        for i in 0..N {
            let d = acc.jtj[(i, i)];
            diag[i] = if d > floor { d } else { floor };
        }
        let mut rejections = 0u32;
        let accepted = loop {
            if lambda > opts.max_lambda || rejections > opts.max_rejections {
                break None;
            }
            let mut a = acc.jtj;
            for i in 0..N {
                a[(i, i)] += lambda * diag[i];
            }
            let step = match a.cholesky() {
                Some(ch) => -ch.solve(&g),
                None => {
                    lambda *= nu;
                    nu *= 2.0;
                    rejections += 1;
                    continue;
                }
            };
            if !step.iter().all(|x| x.is_finite()) {
                lambda *= nu;
                nu *= 2.0;
                rejections += 1;
                continue;
            }
            let trial = problem.retract(&state, &step);
            let mut tacc = Accumulator::<N>::new(trial_jacobian, opts.loss);
            evaluations += 1;
            let ok = problem.evaluate(&trial, &mut tacc).is_ok()
                && if trial_jacobian {
                    finite_system(&tacc)
                } else {
                    tacc.cost.is_finite()
                };
            // Predicted decrease of the quadratic model: -gᵀδ - ½ δᵀ JᵀJ δ.
            let predicted = -(g.dot(&step)) - 0.5 * step.dot(&(acc.jtj * step));
            let actual = cost - tacc.cost;
            if ok && actual > 0.0 && predicted > 0.0 {
                let rho = actual / predicted;
                let f = 1.0 - (2.0 * rho - 1.0) * (2.0 * rho - 1.0) * (2.0 * rho - 1.0);
                lambda *= if f > 1.0 / 3.0 { f } else { 1.0 / 3.0 };
                if lambda < 1e-12 {
                    lambda = 1e-12;
                }
                nu = 2.0;
                break Some((trial, step, tacc));
            }
            if ok && actual == 0.0 && problem.step_size(&state, &step) <= opts.step_tol {
                // No representable progress left.
                break Some((trial, step, tacc));
            }
            lambda *= nu;
            nu *= 2.0;
            rejections += 1;
        };
        let Some((trial, step, tacc)) = accepted else {
            // No damped step reduces the cost. At a minimum whose cost is limited only by
            // rounding this is convergence, otherwise the system is singular.
            let small_gradient = g.amax() <= opts.gradient_tol * 1e4 || cost <= opts.cost_abs_tol * 1e4;
            let t = if small_gradient {
                Termination::Cost
            } else {
                Termination::Singular
            };
            return report(state, &acc, evaluations, iterations, t);
        };
        iterations += 1;
        let new_cost = tacc.cost;
        let nacc = if trial_jacobian {
            let mut nacc = tacc;
            nacc.mirror();
            nacc
        } else {
            let mut nacc = Accumulator::<N>::new(true, opts.loss);
            evaluations += 1;
            if problem.evaluate(&trial, &mut nacc).is_err() || !finite_system(&nacc) {
                return report(state, &acc, evaluations, iterations, Termination::NonFinite);
            }
            nacc.mirror();
            nacc
        };
        let size = problem.step_size(&state, &step);
        state = trial;
        acc = nacc;
        if size <= opts.step_tol {
            return report(state, &acc, evaluations, iterations, Termination::Step);
        }
        if abs(cost - new_cost) <= opts.cost_rel_tol * cost {
            return report(state, &acc, evaluations, iterations, Termination::Cost);
        }
    }
}

/// Evaluate the normal equations at `state` (for covariances after a solve).
pub fn normal_equations<P: Problem<N>, const N: usize>(
    problem: &P,
    state: &P::State,
    loss: Loss,
) -> Result<Accumulator<N>, InvalidState> {
    let mut acc = Accumulator::<N>::new(true, loss);
    problem.evaluate(state, &mut acc)?;
    acc.mirror();
    if finite_system(&acc) {
        Ok(acc)
    } else {
        Err(InvalidState)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exponential fit `y = a exp(b x) + c`: a small nonlinear problem.
    struct Exp {
        trial_jacobian: bool,
    }

    const XS: [f64; 12] = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.2];

    impl Problem<3> for Exp {
        type State = SVector<f64, 3>;

        fn evaluate(&self, p: &SVector<f64, 3>, acc: &mut Accumulator<3>) -> Result<(), InvalidState> {
            for (i, &x) in XS.iter().enumerate() {
                let noise = if i % 2 == 0 { 0.01 } else { -0.01 };
                let outlier = if i == 5 { 0.5 } else { 0.0 };
                let y = 2.0 * libm::exp(-0.7 * x) + 0.3 + noise + outlier;
                let e = libm::exp(p[1] * x);
                let r = SVector::<f64, 1>::new(p[0] * e + p[2] - y);
                if acc.want_jacobian() {
                    acc.push(&r, &SMatrix::<f64, 1, 3>::new(e, p[0] * x * e, 1.0));
                } else {
                    acc.push_residual(&r);
                }
            }
            Ok(())
        }

        fn retract(&self, p: &SVector<f64, 3>, d: &SVector<f64, 3>) -> SVector<f64, 3> {
            p + d
        }

        fn jacobian_in_trials(&self) -> bool {
            self.trial_jacobian
        }
    }

    /// Both trial modes reach the same optimum, and the report's normal equations are exactly
    /// those at the final state.
    #[test]
    fn report_carries_the_final_normal_equations() {
        let start = SVector::<f64, 3>::new(1.0, -0.2, 0.0);
        let mut states = [SVector::<f64, 3>::zeros(); 2];
        for (k, trial_jacobian) in [false, true].into_iter().enumerate() {
            for loss in [Loss::Squared, Loss::Huber { delta: 0.05 }] {
                let p = Exp { trial_jacobian };
                let rep = solve(
                    &p,
                    start,
                    &LmOptions {
                        loss,
                        ..LmOptions::default()
                    },
                );
                assert!(rep.termination.converged(), "{loss:?}: {:?}", rep.termination);
                let normal = rep.normal.expect("normal equations");
                let direct = normal_equations(&p, &rep.state, loss).unwrap();
                assert_eq!(normal.jtj(), direct.jtj());
                assert_eq!(normal.jtr(), direct.jtr());
                assert_eq!(normal.cost().to_bits(), direct.cost().to_bits());
                assert_eq!(normal.cost().to_bits(), rep.cost.to_bits());
                assert_eq!(normal.sum_squares().to_bits(), direct.sum_squares().to_bits());
                if loss == Loss::Squared {
                    assert_eq!(normal.sum_squares(), 2.0 * normal.cost());
                    states[k] = rep.state;
                }
            }
        }
        assert!((states[0] - states[1]).amax() < 1e-9, "{} vs {}", states[0], states[1]);
    }

    /// An unusable start gives no normal equations.
    #[test]
    fn no_normal_equations_without_a_start() {
        struct Bad;
        impl Problem<1> for Bad {
            type State = f64;
            fn evaluate(&self, _: &f64, _: &mut Accumulator<1>) -> Result<(), InvalidState> {
                Err(InvalidState)
            }
            fn retract(&self, s: &f64, d: &SVector<f64, 1>) -> f64 {
                s + d[0]
            }
        }
        let rep = solve(&Bad, 0.0, &LmOptions::default());
        assert_eq!(rep.termination, Termination::NonFinite);
        assert!(rep.normal.is_none());
    }
}
