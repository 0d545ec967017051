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

/// Streams residual blocks into the normal equations.
#[derive(Clone, Debug)]
pub struct Accumulator<const N: usize> {
    jtj: SMatrix<f64, N, N>,
    jtr: SVector<f64, N>,
    cost: f64,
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
        let (rho, w) = match self.loss {
            Loss::Squared => (s2, 1.0),
            Loss::Huber { delta } => {
                if s2 <= delta * delta {
                    (s2, 1.0)
                } else {
                    let s = sqrt(s2);
                    (2.0 * delta * s - delta * delta, delta / s)
                }
            }
        };
        self.cost += 0.5 * rho;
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
        self.blocks += 1;
        self.residuals += M;
    }

    /// `0.5 · Σ ρ(‖r_b‖)`.
    pub fn cost(&self) -> f64 {
        self.cost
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
}

fn finite_system<const N: usize>(acc: &Accumulator<N>) -> bool {
    acc.cost.is_finite() && acc.jtr.iter().all(|x| x.is_finite()) && acc.jtj.iter().all(|x| x.is_finite())
}

/// Minimise the problem's cost from `start`.
pub fn solve<P: Problem<N>, const N: usize>(problem: &P, start: P::State, opts: &LmOptions) -> Report<P::State, N> {
    let mut state = start;
    let mut evaluations = 1u32;
    let mut acc = Accumulator::<N>::new(true, opts.loss);
    let report = |state, cost, evaluations, iterations, termination| Report {
        state,
        cost,
        iterations,
        evaluations,
        termination,
    };
    if problem.evaluate(&state, &mut acc).is_err() || !finite_system(&acc) {
        return report(state, f64::INFINITY, evaluations, 0, Termination::NonFinite);
    }
    acc.mirror();
    let mut lambda = opts.initial_lambda;
    let mut nu = 2.0;
    let mut iterations = 0u32;
    loop {
        let cost = acc.cost;
        if cost <= opts.cost_abs_tol {
            return report(state, cost, evaluations, iterations, Termination::Cost);
        }
        let g = acc.jtr;
        if g.amax() <= opts.gradient_tol {
            return report(state, cost, evaluations, iterations, Termination::Gradient);
        }
        if iterations >= opts.max_iterations {
            return report(state, cost, evaluations, iterations, Termination::IterationLimit);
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
                    return report(state, cost, evaluations, iterations, Termination::Cost);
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
        let mut smallest_step = f64::INFINITY;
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
            smallest_step = smallest_step.min(problem.step_size(&state, &step));
            let trial = problem.retract(&state, &step);
            let mut tacc = Accumulator::<N>::new(false, opts.loss);
            evaluations += 1;
            let ok = problem.evaluate(&trial, &mut tacc).is_ok() && tacc.cost.is_finite();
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
                break Some((trial, step, tacc.cost));
            }
            if ok && actual == 0.0 && problem.step_size(&state, &step) <= opts.step_tol {
                // No representable progress left.
                break Some((trial, step, tacc.cost));
            }
            lambda *= nu;
            nu *= 2.0;
            rejections += 1;
        };
        let Some((trial, step, new_cost)) = accepted else {
            // No damped step reduces the cost. At a minimum whose cost is limited only by
            // rounding this is convergence, otherwise the system is singular.
            let small_gradient = g.amax() <= opts.gradient_tol * 1e4 || cost <= opts.cost_abs_tol * 1e4;
            let t = if small_gradient {
                Termination::Cost
            } else {
                Termination::Singular
            };
            return report(state, cost, evaluations, iterations, t);
        };
        iterations += 1;
        let mut nacc = Accumulator::<N>::new(true, opts.loss);
        evaluations += 1;
        if problem.evaluate(&trial, &mut nacc).is_err() || !finite_system(&nacc) {
            return report(state, cost, evaluations, iterations, Termination::NonFinite);
        }
        nacc.mirror();
        let size = problem.step_size(&state, &step);
        state = trial;
        acc = nacc;
        if size <= opts.step_tol {
            return report(state, acc.cost, evaluations, iterations, Termination::Step);
        }
        if abs(cost - new_cost) <= opts.cost_rel_tol * cost {
            return report(state, acc.cost, evaluations, iterations, Termination::Cost);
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
