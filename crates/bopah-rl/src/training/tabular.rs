//! What a tabular job computes, as one pure function: the model built from
//! an uploaded dataset (transition counts per fold; reward = the mean logged reward per (s, a)
//! over the whole dataset, 0 where unseen; the behaviour policy estimated from counts or given),
//! the algorithm run on it, and the numbers a result reports. No I/O and no threads: the worker
//! calls it on a blocking thread with a progress callback that also carries cancellation.

use std::ops::ControlFlow;

use crate::data::dataset::TabularDataset;
use crate::data::params::{BehaviourSource, TabularJobSpec};
use crate::rl::off_policy::{off_policy_estimate, LoggedDecision, OffPolicyEstimate};
use crate::rl::tabular::algorithm::{solve, TabularAlgorithm};
use crate::rl::tabular::bopah::{Canceled, CurvePoint, Progress};
use crate::rl::tabular::model::{fold_bounds, Trajectory};
use crate::rl::tabular::{rho, TabularProblem, TransitionCounts, UnseenPairs};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Everything a finished tabular job reports.
#[derive(Debug, Clone)]
pub struct TabularReport {
    pub states: usize,
    pub actions: usize,
    /// `pi(a|s)`, row-major.
    pub policy: Vec<f64>,
    /// `alpha(s)` per state (BOPAH only) and how it is parameterised (`global`, `tied-D`,
    /// `per-state`).
    pub alpha: Option<(String, Vec<f64>)>,
    /// BOPAH: the mean validation value over folds at the final alpha. Baselines: the policy's
    /// value on fold 0's validation model.
    pub validation_return: f64,
    pub validation_curve: Vec<CurvePoint>,
    /// The policy's value on the MLE model of the whole dataset.
    pub train_return: f64,
    /// The behaviour policy's value on fold 0's validation model.
    pub behaviour_validation_return: f64,
    pub iterations: usize,
    /// The model settings actually used (resolved defaults).
    pub gamma: f64,
    pub initial_state: usize,
    /// The reward table the models used (mean logged reward).
    pub reward: Vec<f64>,
    /// The behaviour policy the algorithm used.
    pub behaviour_policy: Vec<f64>,
    /// Importance-sampling estimates of the policy's value on fold 0's validation episodes;
    /// `None` if a logged action has probability 0 under the behaviour policy used.
    pub off_policy: Option<OffPolicyReport>,
}

/// Off-policy evaluation of the trained policy on held-out episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct OffPolicyReport {
    pub estimate: OffPolicyEstimate,
    /// `logged` (every validation row carries `behaviour_prob`) or `model` (the behaviour
    /// policy the algorithm used).
    pub behaviour: &'static str,
    /// The validation episodes' mean discounted return (the behaviour policy's own value).
    pub behaviour_return: f64,
}

/// Bootstrap resamples of the off-policy interval.
pub const OFF_POLICY_RESAMPLES: usize = 200;

fn off_policy_report(
    dataset: &TabularDataset,
    validation: &[usize],
    policy: &[f64],
    behaviour_policy: &[f64],
    gamma: f64,
    seed: u64,
) -> Option<OffPolicyReport> {
    let a_n = dataset.actions;
    let steps = || validation.iter().flat_map(|&i| &dataset.episodes[i].steps);
    let logged = steps().all(|s| s.behaviour_prob.is_some());
    let episodes: Vec<Vec<LoggedDecision>> = validation
        .iter()
        .map(|&i| {
            dataset.episodes[i]
                .steps
                .iter()
                .map(|s| LoggedDecision {
                    reward: s.reward,
                    target_prob: policy[s.state * a_n + s.action],
                    behaviour_prob: if logged {
                        s.behaviour_prob.unwrap_or(1.0)
                    } else {
                        behaviour_policy[s.state * a_n + s.action]
                    },
                })
                .collect()
        })
        .collect();
    if episodes.is_empty() || episodes.iter().flatten().any(|d| d.behaviour_prob <= 0.0) {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let estimate = off_policy_estimate(&episodes, gamma, OFF_POLICY_RESAMPLES, &mut rng);
    let behaviour_return = episodes
        .iter()
        .map(|e| {
            e.iter()
                .enumerate()
                .map(|(t, d)| gamma.powi(t as i32) * d.reward)
                .sum::<f64>()
        })
        .sum::<f64>()
        / episodes.len() as f64;
    Some(OffPolicyReport {
        estimate,
        behaviour: if logged { "logged" } else { "model" },
        behaviour_return,
    })
}

/// The most frequent first state of the episodes (lowest id on ties).
pub fn most_frequent_initial_state(dataset: &TabularDataset) -> usize {
    let mut counts = vec![0usize; dataset.states];
    for e in &dataset.episodes {
        if let Some(first) = e.steps.first() {
            counts[first.state] += 1;
        }
    }
    let mut best = 0;
    for (s, c) in counts.iter().enumerate() {
        if *c > counts[best] {
            best = s;
        }
    }
    best
}

fn folds_of(algorithm: &TabularAlgorithm) -> usize {
    match algorithm {
        TabularAlgorithm::Bopah { config, .. } => config.folds,
        _ => 2,
    }
}

/// Run the job. `progress` is called once per outer step (BOPAH) and may cancel by `Break`;
/// `seed` drives the off-policy bootstrap (the tabular algorithms themselves are deterministic).
pub fn run_tabular_job(
    dataset: &TabularDataset,
    spec: &TabularJobSpec,
    seed: u64,
    progress: &mut dyn FnMut(Progress) -> ControlFlow<()>,
) -> Result<TabularReport, Canceled> {
    let trajectories: Vec<Trajectory> = dataset.trajectories();
    let (s_n, a_n) = (dataset.states, dataset.actions);
    let counts = TransitionCounts::from_trajectories(s_n, a_n, &trajectories);
    let reward = counts.mean_reward();
    let behaviour_policy = match &spec.behaviour_policy {
        BehaviourSource::Estimated => counts.behaviour_policy(0.0),
        BehaviourSource::Explicit(table) => table.clone(),
    };
    let initial_state = spec
        .initial_state
        .unwrap_or_else(|| most_frequent_initial_state(dataset));
    let problem = TabularProblem {
        states: s_n,
        actions: a_n,
        gamma: spec.gamma,
        initial_state,
        reward: &reward,
        behaviour_policy: &behaviour_policy,
        trajectories: &trajectories,
        unseen: spec
            .absorbing_state
            .map_or(UnseenPairs::Terminal, UnseenPairs::Absorbing),
    };
    let outcome = solve(&problem, &spec.algorithm, progress)?;
    // The whole-data model from the counts already made; fold 0's validation model from its
    // held-out episodes (those outside its training range), built once.
    let whole = counts.mle_mdp(problem.gamma, initial_state, reward.clone(), problem.unseen);
    let train_return = rho(&whole, &outcome.policy);
    let folds = folds_of(&spec.algorithm).min(trajectories.len()).max(1);
    let (lo, hi) = fold_bounds(trajectories.len(), folds)[0];
    let validation: Vec<usize> = (0..trajectories.len())
        .filter(|i| trajectories.len() < 2 || *i < lo || *i >= hi)
        .collect();
    let validation_model = problem.model(validation.iter().map(|&i| &trajectories[i]));
    let behaviour_validation_return = rho(&validation_model, &behaviour_policy);
    let validation_return = outcome
        .validation_return
        .unwrap_or_else(|| rho(&validation_model, &outcome.policy));
    let alpha = match (&spec.algorithm, outcome.alpha) {
        (TabularAlgorithm::Bopah { parameterisation, .. }, Some(values)) => Some((parameterisation.name(), values)),
        _ => None,
    };
    let off_policy = off_policy_report(
        dataset,
        &validation,
        &outcome.policy,
        &behaviour_policy,
        spec.gamma,
        seed,
    );
    Ok(TabularReport {
        off_policy,
        states: s_n,
        actions: a_n,
        policy: outcome.policy,
        alpha,
        validation_return,
        validation_curve: outcome.validation_curve,
        train_return,
        behaviour_validation_return,
        iterations: outcome.iterations,
        gamma: spec.gamma,
        initial_state,
        reward,
        behaviour_policy,
    })
}
