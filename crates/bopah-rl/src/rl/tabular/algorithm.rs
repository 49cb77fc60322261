//! One entry point for every tabular algorithm: BOPAH (§5) and the §7.1 baselines, run on a
//! [`TabularProblem`], so that the command line, the benchmarks and the service share it.

use std::ops::ControlFlow;

use super::alpha::AlphaParameterisation;
use super::baselines;
use super::bopah::{bopah_with, BopahConfig, Canceled, CurvePoint, FoldMap, Progress, Sequential, TabularProblem};
use super::model::TransitionCounts;

/// A tabular algorithm with its hyperparameter.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TabularAlgorithm {
    Bopah {
        parameterisation: AlphaParameterisation,
        config: BopahConfig,
    },
    BasicRl,
    Ramdp {
        kappa: f64,
    },
    RobustMdp {
        delta: f64,
    },
    Spibb {
        n_wedge: f64,
    },
    SpibbLeq {
        n_wedge: f64,
    },
}

impl TabularAlgorithm {
    pub fn name(&self) -> &'static str {
        match self {
            TabularAlgorithm::Bopah { .. } => "bopah",
            TabularAlgorithm::BasicRl => "basic-rl",
            TabularAlgorithm::Ramdp { .. } => "ramdp",
            TabularAlgorithm::RobustMdp { .. } => "robust-mdp",
            TabularAlgorithm::Spibb { .. } => "spibb",
            TabularAlgorithm::SpibbLeq { .. } => "spibb-leq",
        }
    }
}

/// What any tabular algorithm returns.
#[derive(Debug, Clone)]
pub struct TabularOutcome {
    pub policy: Vec<f64>,
    /// Final `alpha(s)` (BOPAH only).
    pub alpha: Option<Vec<f64>>,
    pub initial_hypergradient: Option<Vec<f64>>,
    pub iterations: usize,
    pub validation_curve: Vec<CurvePoint>,
    pub validation_return: Option<f64>,
}

/// Run `algorithm` on `problem`; baselines use the MLE model of all trajectories.
pub fn solve(
    problem: &TabularProblem,
    algorithm: &TabularAlgorithm,
    progress: &mut dyn FnMut(Progress) -> ControlFlow<()>,
) -> Result<TabularOutcome, Canceled> {
    solve_with(problem, algorithm, progress, &Sequential)
}

/// [`solve`] with BOPAH's folds run by `fold_map`.
pub fn solve_with(
    problem: &TabularProblem,
    algorithm: &TabularAlgorithm,
    progress: &mut dyn FnMut(Progress) -> ControlFlow<()>,
    fold_map: &impl FoldMap,
) -> Result<TabularOutcome, Canceled> {
    if let TabularAlgorithm::Bopah {
        parameterisation,
        config,
    } = algorithm
    {
        let r = bopah_with(problem, parameterisation, config, progress, fold_map)?;
        return Ok(TabularOutcome {
            policy: r.policy,
            alpha: Some(r.alpha),
            initial_hypergradient: Some(r.initial_hypergradient),
            iterations: r.iterations,
            validation_curve: r.validation_curve,
            validation_return: Some(r.validation_return),
        });
    }
    let counts = TransitionCounts::from_trajectories(problem.states, problem.actions, problem.trajectories);
    let mle = counts.mle_mdp(
        problem.gamma,
        problem.initial_state,
        problem.reward.to_vec(),
        problem.unseen,
    );
    let n = &counts.pair_count;
    let mu = problem.behaviour_policy;
    let policy = match algorithm {
        TabularAlgorithm::BasicRl => baselines::basic_rl(&mle),
        TabularAlgorithm::Ramdp { kappa } => baselines::ramdp(&mle, n, *kappa),
        TabularAlgorithm::RobustMdp { delta } => baselines::robust_mdp(&mle, n, *delta),
        TabularAlgorithm::Spibb { n_wedge } => baselines::spibb(&mle, mu, n, *n_wedge),
        TabularAlgorithm::SpibbLeq { n_wedge } => baselines::spibb_leq(&mle, mu, n, *n_wedge),
        TabularAlgorithm::Bopah { .. } => unreachable!("handled above"),
    };
    Ok(TabularOutcome {
        policy,
        alpha: None,
        initial_hypergradient: None,
        iterations: 0,
        validation_curve: Vec::new(),
        validation_return: None,
    })
}

/// Run without progress reports or cancellation.
pub fn solve_quietly(problem: &TabularProblem, algorithm: &TabularAlgorithm) -> TabularOutcome {
    solve(problem, algorithm, &mut |_| ControlFlow::Continue(())).expect("never canceled")
}

/// The default hyperparameter of each baseline when none is given (the reference's defaults
/// where it has one: `kappa = 0.003`, `N_wedge = 5`; `delta = 0.1` for Robust MDP).
pub const DEFAULT_KAPPA: f64 = 0.003;
pub const DEFAULT_DELTA: f64 = 0.1;
pub const DEFAULT_N_WEDGE: f64 = 5.0;
