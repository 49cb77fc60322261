//! Model-based BOPAH (paper §5, eq. 8–10): split the trajectories into folds, solve the
//! KL-regularised train MDP of each fold, ascend the validation value by its exact hypergradient
//! (Theorem 5.1), and return the final policy.
//!
//! Two profiles:
//! * [`Profile::Reference`] is the authors' code (`finite_mdp.py`): contiguous folds that swap
//!   roles, each fold's gradient clipped to `[-10, 10]` and averaged, `psi <- max(psi + 0.01 g,
//!   0.001)` for at most 3000 steps, stopping when `max |g| < 1e-6` or every `alpha` sits at the
//!   floor with a negative gradient; then floor states get `alpha = 0` and the policy is the mean
//!   of the fold policies.
//! * [`Profile::Paper`] is our reading of the paper: Adam ascent on `log psi` (so `alpha` stays
//!   positive without a floor), early stopping on the mean validation value, and the deployed
//!   policy `pi_alpha*` solved on the model of all the data, as §5.1 says ("deploy `pi_alpha*`").

use std::ops::ControlFlow;

use crate::rl::adam::Adam;
/// How the folds of one outer step are run (see [`crate::rl::fold_map`]).
pub use crate::rl::fold_map::{FoldMap, Sequential};

use super::alpha::AlphaParameterisation;
use super::behaviour::BehaviourPolicy;
use super::hypergradient::{hypergradient_with, AdjointWarmStart, HypergradientForm, HypergradientOptions};
use super::kl_policy_iteration::{kl_regularised_policy_iteration, KlRegularisedSolution, Start, POLICY_TOLERANCE};
use super::mdp::FiniteMdp;
use super::model::{fold_bounds, Trajectory, TransitionCounts, UnseenPairs};

/// Which BOPAH variant to run (see module docs).
pub use crate::rl::profile::Profile;

/// Hyperparameters of the outer (hypergradient) loop.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BopahConfig {
    pub profile: Profile,
    /// Number of folds `K` (2: the halves swap roles; more: train on 1/K, validate on the rest).
    pub folds: usize,
    pub max_iterations: usize,
    /// Step size: 0.01 in linear space (reference), Adam's rate on `log psi` (paper).
    pub learning_rate: f64,
    /// Lower bound on `psi` (reference profile).
    pub alpha_floor: f64,
    /// Per-fold gradient clip (reference profile); infinite (JSON null) for none.
    #[serde(deserialize_with = "null_is_infinite")]
    pub gradient_clip: f64,
    /// Stop when `max |g| <` this.
    pub gradient_tolerance: f64,
    /// Paper profile: stop after this many steps without a better validation value.
    pub patience: usize,
    /// Initial `psi`; `None` means `max(1 / N_trajectories, floor)`.
    pub initial_alpha: Option<f64>,
}

/// JSON has no infinity: serde_json writes it as null, and null reads back as infinity.
fn null_is_infinite<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::INFINITY))
}

impl BopahConfig {
    pub fn new(profile: Profile) -> Self {
        match profile {
            Profile::Reference => BopahConfig {
                profile,
                folds: 2,
                max_iterations: 3000,
                learning_rate: 0.01,
                alpha_floor: 0.001,
                gradient_clip: 10.0,
                gradient_tolerance: 1e-6,
                patience: usize::MAX,
                initial_alpha: None,
            },
            Profile::Paper => BopahConfig {
                profile,
                folds: 2,
                max_iterations: 300,
                learning_rate: 0.1,
                alpha_floor: 1e-6,
                gradient_clip: f64::INFINITY,
                gradient_tolerance: 1e-7,
                patience: 30,
                initial_alpha: None,
            },
        }
    }
}

/// The data BOPAH learns from.
#[derive(Debug, Clone)]
pub struct TabularProblem<'a> {
    pub states: usize,
    pub actions: usize,
    pub gamma: f64,
    pub initial_state: usize,
    /// Reward table used in every model (the paper's known `R`, or an empirical estimate).
    pub reward: &'a [f64],
    /// `mu(a|s)`.
    pub behaviour_policy: &'a [f64],
    pub trajectories: &'a [Trajectory],
    pub unseen: UnseenPairs,
}

impl TabularProblem<'_> {
    /// The MLE model of the given trajectories.
    pub fn model<'b>(&self, trajectories: impl IntoIterator<Item = &'b Trajectory>) -> FiniteMdp {
        TransitionCounts::from_trajectories(self.states, self.actions, trajectories).mle_mdp(
            self.gamma,
            self.initial_state,
            self.reward.to_vec(),
            self.unseen,
        )
    }

    /// `(train, valid)` models of every fold.
    pub fn fold_models(&self, folds: usize) -> Vec<(FiniteMdp, FiniteMdp)> {
        let bounds = fold_bounds(self.trajectories.len(), folds);
        (0..folds)
            .map(|i| {
                let (lo, hi) = bounds[i];
                let train = self.model(&self.trajectories[lo..hi]);
                let valid = self.model(self.trajectories[..lo].iter().chain(&self.trajectories[hi..]));
                (train, valid)
            })
            .collect()
    }
}

/// One point of the validation curve.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    pub iteration: usize,
    /// Mean over folds of `rho_valid(pi*_alpha)`.
    pub validation_return: f64,
    pub alpha_mean: f64,
}

/// Progress report passed to the caller's callback once per outer step.
#[derive(Debug, Clone)]
pub struct Progress<'a> {
    pub iteration: usize,
    pub max_iterations: usize,
    pub point: &'a CurvePoint,
}

/// What BOPAH returns.
#[derive(Debug, Clone)]
pub struct BopahResult {
    /// Learned `psi`.
    pub psi: Vec<f64>,
    /// Final `alpha(s)` per state (reference: 0 where `psi` ended at the floor).
    pub alpha: Vec<f64>,
    pub policy: Vec<f64>,
    pub iterations: usize,
    /// Fold 0's hypergradient at the initial `psi`, per parameter.
    pub initial_hypergradient: Vec<f64>,
    pub validation_curve: Vec<CurvePoint>,
    /// Validation value (mean over folds) at the returned `psi`.
    pub validation_return: f64,
}

/// The caller stopped the run through the progress callback.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("BOPAH run canceled")]
pub struct Canceled;

struct FoldState {
    train: FiniteMdp,
    valid: FiniteMdp,
    /// The last inner solution (warm start of the next inner solve).
    warm: Option<KlRegularisedSolution>,
    /// The last hypergradient's linear-system solutions.
    adjoint: AdjointWarmStart,
}

/// Mean validation value and mean (clipped) per-parameter gradient over folds at `psi`.
#[allow(clippy::too_many_arguments)]
fn fold_gradients(
    folds: &mut [FoldState],
    behaviour: &BehaviourPolicy,
    param: &AlphaParameterisation,
    psi: &[f64],
    clip: f64,
    form: HypergradientForm,
    first: &mut Option<Vec<f64>>,
    fold_map: &impl FoldMap,
) -> (f64, Vec<f64>) {
    let alpha = param.alpha(psi);
    let per_fold = fold_map.map(folds, &|fold: &mut FoldState| {
        let start = fold.warm.as_ref().map_or(Start::Uniform, Start::SameModel);
        let sol = kl_regularised_policy_iteration(&fold.train, behaviour, &alpha, start, POLICY_TOLERANCE);
        let options = HypergradientOptions {
            form,
            warm: Some(&mut fold.adjoint),
        };
        let hg = hypergradient_with(&fold.train, &fold.valid, behaviour, param, &alpha, &sol, options);
        fold.warm = Some(sol);
        hg
    });
    if first.is_none() {
        *first = Some(per_fold[0].per_parameter.clone());
    }
    let mut mean = vec![0.0; param.dof()];
    let mut value = 0.0;
    for hg in &per_fold {
        for (m, g) in mean.iter_mut().zip(&hg.per_parameter) {
            *m += g.clamp(-clip, clip);
        }
        value += hg.valid_value;
    }
    let k = folds.len() as f64;
    mean.iter_mut().for_each(|m| *m /= k);
    (value / k, mean)
}

/// Run BOPAH. `progress` is called once per outer step; returning `Break` cancels the run.
pub fn bopah(
    problem: &TabularProblem,
    param: &AlphaParameterisation,
    config: &BopahConfig,
    progress: &mut dyn FnMut(Progress) -> ControlFlow<()>,
) -> Result<BopahResult, Canceled> {
    bopah_with(problem, param, config, progress, &Sequential)
}

/// [`bopah`] with the folds of each step run by `fold_map`.
pub fn bopah_with(
    problem: &TabularProblem,
    param: &AlphaParameterisation,
    config: &BopahConfig,
    progress: &mut dyn FnMut(Progress) -> ControlFlow<()>,
    fold_map: &impl FoldMap,
) -> Result<BopahResult, Canceled> {
    let n = problem.trajectories.len().max(1) as f64;
    let init = config.initial_alpha.unwrap_or(1.0 / n).max(config.alpha_floor);
    let mut psi = vec![init; param.dof()];
    let mut folds: Vec<FoldState> = problem
        .fold_models(config.folds)
        .into_iter()
        .map(|(train, valid)| FoldState {
            train,
            valid,
            warm: None,
            adjoint: AdjointWarmStart::default(),
        })
        .collect();
    let behaviour = &BehaviourPolicy::new(problem.behaviour_policy.to_vec());
    let form = match config.profile {
        Profile::Reference => HypergradientForm::ReferenceCode,
        Profile::Paper => HypergradientForm::Exact,
    };
    let mut first = None;
    let mut curve = Vec::new();
    let mut iterations = 0;
    // Adam on `log psi` (paper profile).
    let mut adam = Adam::new(psi.len(), config.learning_rate);
    let mut best = (f64::NEG_INFINITY, psi.clone());
    let mut since_best = 0;
    let mut last_value;
    loop {
        let (value, g) = fold_gradients(
            &mut folds,
            behaviour,
            param,
            &psi,
            config.gradient_clip,
            form,
            &mut first,
            fold_map,
        );
        last_value = value;
        let point = CurvePoint {
            iteration: iterations,
            validation_return: value,
            alpha_mean: param.alpha(&psi).iter().sum::<f64>() / param.states() as f64,
        };
        if progress(Progress {
            iteration: iterations,
            max_iterations: config.max_iterations,
            point: &point,
        })
        .is_break()
        {
            return Err(Canceled);
        }
        curve.push(point);
        if iterations >= config.max_iterations {
            break;
        }
        let max_g = g.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        match config.profile {
            Profile::Reference => {
                let at_floor = psi.iter().all(|&p| p == config.alpha_floor) && g.iter().all(|&x| x < 0.0);
                if max_g < config.gradient_tolerance || at_floor {
                    break;
                }
                for (p, gi) in psi.iter_mut().zip(&g) {
                    *p = (*p + config.learning_rate * gi).max(config.alpha_floor);
                }
            }
            Profile::Paper => {
                if value > best.0 + 1e-12 {
                    best = (value, psi.clone());
                    since_best = 0;
                } else {
                    since_best += 1;
                }
                if max_g < config.gradient_tolerance || since_best >= config.patience {
                    break;
                }
                // d rho / d log psi = psi * d rho / d psi.
                let log_gradient: Vec<f64> = g.iter().zip(&psi).map(|(gi, p)| gi * p).collect();
                let mut log_psi: Vec<f64> = psi.iter().map(|p| p.ln()).collect();
                adam.ascend(&mut log_psi, &log_gradient);
                for (p, l) in psi.iter_mut().zip(&log_psi) {
                    *p = l.exp().max(config.alpha_floor);
                }
            }
        }
        iterations += 1;
    }
    let (validation_return, psi) = match config.profile {
        Profile::Paper if best.0 > last_value => best,
        _ => (last_value, psi),
    };
    let mut alpha = param.alpha(&psi);
    let policy = match config.profile {
        Profile::Reference => {
            for a in alpha.iter_mut() {
                if *a == config.alpha_floor {
                    *a = 0.0;
                }
            }
            let mut mean = vec![0.0; problem.states * problem.actions];
            for fold in &folds {
                let sol =
                    kl_regularised_policy_iteration(&fold.train, behaviour, &alpha, Start::Uniform, POLICY_TOLERANCE);
                for (m, p) in mean.iter_mut().zip(&sol.policy) {
                    *m += p / folds.len() as f64;
                }
            }
            mean
        }
        Profile::Paper => {
            let all = problem.model(problem.trajectories);
            // Start from fold 0's policy; it belongs to another model, so nothing else is reused.
            let start = folds[0]
                .warm
                .as_ref()
                .map_or(Start::Uniform, |w| Start::Policy(&w.policy, Some(&w.v_reg)));
            kl_regularised_policy_iteration(&all, behaviour, &alpha, start, POLICY_TOLERANCE).policy
        }
    };
    Ok(BopahResult {
        psi,
        alpha,
        policy,
        iterations,
        initial_hypergradient: first.unwrap_or_default(),
        validation_curve: curve,
        validation_return,
    })
}
