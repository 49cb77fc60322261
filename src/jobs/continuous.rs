//! What a continuous-control job computes, as one function with no I/O: the paper's protocol
//! (§7.2, continuous.md) on an uploaded dataset, with a progress callback that also carries
//! cancellation.
//!
//! Split by trajectory in stored order (the first 80% train, the last 20% validation; BC uses
//! all), observations standardised with the train mean and std (+1e-3), actions divided by
//! `max_action`, rewards raw; RBF centres by the cover tree over (up to 10^4 shuffled) train
//! observations. Every `eval_interval` steps: the validation-return estimates (valid critic and
//! clipped IS) and, for a known environment, the mean true return of `eval_episodes` episodes
//! with the policy's mean action.

use std::ops::ControlFlow;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::continuous::ContinuousDataset;
use crate::data::continuous_params::{AlphaProfile, ContinuousAlgorithm, ContinuousJobSpec};
use crate::rl::continuous::ac_bopah::{
    AcBopah, AcBopahConfig, AlphaFeatures, HypergradientConfig, Transitions, ValidationTrajectory,
};
use crate::rl::continuous::alpha::AlphaParameters;
use crate::rl::continuous::behaviour_model::BehaviourModel;
use crate::rl::continuous::features::RbfFeatures;
use crate::rl::continuous::policy::{ContinuousPolicy, Standardiser};
use crate::rl::envs::pendulum::{Pendulum, PendulumVersion};
use crate::rl::tabular::bopah::Canceled;

/// Observations the cover tree sees at most.
pub const COVER_TREE_POINTS: usize = 10_000;

/// A point of the validation-return curve.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct ContinuousCurvePoint {
    pub step: u64,
    /// Mean `V_valid(s_0)` over the validation trajectories (AC-BOPAH only).
    pub critic_estimate: Option<f64>,
    /// Clipped per-decision importance sampling on the validation trajectories, against the
    /// fitted behaviour model (null for BC, which has none).
    pub is_estimate: Option<f64>,
    /// Mean of `xi` (AC-BOPAH) or the fixed alpha (KLAC).
    pub xi_mean: Option<f64>,
}

/// A true evaluation in the environment.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct EvaluationPoint {
    pub step: u64,
    /// Mean undiscounted return with the policy's mean action.
    pub mean_return: f64,
    pub std_error: f64,
    pub episodes: usize,
}

/// The learned alpha: features and parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedAlpha {
    pub xi: Vec<f64>,
    /// `None`: one global alpha.
    pub features: Option<RbfFeatures>,
    pub hypergradient_steps: usize,
}

/// Everything a finished continuous job reports.
#[derive(Debug, Clone)]
pub struct ContinuousReport {
    pub policy: ContinuousPolicy,
    pub alpha: Option<LearnedAlpha>,
    pub validation_curve: Vec<ContinuousCurvePoint>,
    pub evaluations: Vec<EvaluationPoint>,
    pub train_episodes: usize,
    pub validation_episodes: usize,
    /// Mean discounted return of the validation trajectories (the behaviour policy's value).
    pub behaviour_validation_return: f64,
    pub steps: u64,
}

/// Progress of a running job.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousProgress {
    pub step: u64,
    pub steps: u64,
    pub message: String,
}

struct Prepared {
    train: Transitions,
    valid: Transitions,
    trajectories: Vec<ValidationTrajectory>,
    observations: Standardiser,
    max_action: f32,
    train_episodes: usize,
}

fn prepare(dataset: &ContinuousDataset, spec: &ContinuousJobSpec) -> Prepared {
    let (od, ad) = (dataset.observation_dim, dataset.action_dim);
    let n = dataset.episodes.len();
    let n_train = match spec.algorithm {
        ContinuousAlgorithm::Bc => n,
        _ => n - ((n as f64 * spec.validation_fraction).round() as usize).clamp(1, n - 1),
    };
    let max_action = spec.max_action.map(|m| m as f32).unwrap_or_else(|| {
        dataset
            .episodes
            .iter()
            .flat_map(|e| e.steps.iter().flat_map(|s| s.action.iter().map(|a| a.abs())))
            .fold(0.0f32, f32::max)
            .max(1e-6)
    });
    let train_rows: Vec<f32> = dataset.episodes[..n_train]
        .iter()
        .flat_map(|e| e.steps.iter().flat_map(|s| s.state.iter().copied()))
        .collect();
    let observations = Standardiser::fit(&train_rows, od);
    let transitions = |episodes: &[crate::data::episodes::Episode<crate::data::continuous::ContinuousStep>]| {
        let mut t = Transitions::new(od, ad);
        for e in episodes {
            for s in &e.steps {
                let a: Vec<f32> = s.action.iter().map(|x| x / max_action).collect();
                t.push(
                    &observations.apply(&s.state),
                    &a,
                    s.reward as f32,
                    &observations.apply(&s.next_state),
                    s.terminal,
                );
            }
        }
        t
    };
    let valid_episodes = &dataset.episodes[n_train..];
    Prepared {
        train: transitions(&dataset.episodes[..n_train]),
        valid: transitions(valid_episodes),
        trajectories: valid_episodes
            .iter()
            .map(|e| ValidationTrajectory {
                observations: e.steps.iter().flat_map(|s| observations.apply(&s.state)).collect(),
                actions: e
                    .steps
                    .iter()
                    .flat_map(|s| s.action.iter().map(|x| x / max_action))
                    .collect(),
                rewards: e.steps.iter().map(|s| s.reward as f32).collect(),
            })
            .collect(),
        observations,
        max_action,
        train_episodes: n_train,
    }
}

/// Mean and standard error of the true return over `episodes` Pendulum episodes with the
/// policy's mean action.
pub fn evaluate_on_pendulum(
    policy: &ContinuousPolicy,
    version: PendulumVersion,
    episodes: usize,
    rng: &mut impl Rng,
) -> (f64, f64) {
    let returns: Vec<f64> = (0..episodes)
        .map(|_| {
            let mut env = Pendulum::reset(version, rng);
            let mut total = 0.0;
            loop {
                let obs = env.observation().map(|x| x as f32);
                let a = policy.act(&obs, false, rng).action[0];
                let step = env.step(f64::from(a));
                total += step.reward;
                if step.terminal || step.timeout {
                    return total;
                }
            }
        })
        .collect();
    let n = returns.len() as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, (var / n).sqrt())
}

fn agent_for(spec: &ContinuousJobSpec, prepared: &Prepared, rng: &mut ChaCha8Rng) -> AcBopah {
    let (od, ad) = (prepared.train.observation_dim, prepared.train.action_dim);
    let config = AcBopahConfig {
        hidden: spec.hidden,
        kl_hidden: spec.kl_hidden,
        gamma: spec.gamma as f32,
        learning_rate: spec.learning_rate as f32,
        batch: spec.batch_size,
        heads: spec.heads,
        lipschitz: spec.lipschitz as f32,
        hypergradient: HypergradientConfig {
            interval: spec.hypergradient_interval,
            warmup: spec.hypergradient_warmup,
            actions: spec.hypergradient_actions,
            trajectories: spec.hypergradient_trajectories,
            learning_rate: spec.alpha_learning_rate,
            ..HypergradientConfig::default()
        },
        ..AcBopahConfig::default()
    };
    let parameters = |profile: AlphaProfile, d: usize| match profile {
        AlphaProfile::Paper => AlphaParameters::Log {
            log_xi: vec![spec.alpha_init.unwrap_or(1e2).ln(); d],
            bounds: None,
        },
        AlphaProfile::Reference => AlphaParameters::Reference {
            log_dep: vec![0.0; d],
            log_ind: spec.alpha_init.unwrap_or(1.0).ln(),
        },
    };
    match spec.algorithm {
        ContinuousAlgorithm::AcBopah { profile, centres } => {
            let mut rows: Vec<Vec<f64>> = prepared
                .train
                .observations
                .chunks(od)
                .map(|r| r.iter().map(|&x| f64::from(x)).collect())
                .collect();
            rows.shuffle(rng);
            rows.truncate(COVER_TREE_POINTS);
            let points: Vec<f64> = rows.concat();
            let features = RbfFeatures::fit(&points, od, centres);
            let d = features.len();
            AcBopah::new(
                od,
                ad,
                AlphaFeatures::Rbf(features),
                parameters(profile, d),
                config,
                rng,
            )
        }
        ContinuousAlgorithm::AcBopahSingle { profile } => {
            let alpha = match parameters(profile, 1) {
                // One global alpha in the reference's bounds [0.75, 500].
                AlphaParameters::Reference { log_ind, .. } => AlphaParameters::Log {
                    log_xi: vec![log_ind],
                    bounds: Some((0.75, 500.0)),
                },
                p => p,
            };
            AcBopah::new(od, ad, AlphaFeatures::Constant, alpha, config, rng)
        }
        ContinuousAlgorithm::Klac { alpha } => AcBopah::klac(od, ad, alpha, config, rng),
        ContinuousAlgorithm::Bc => unreachable!("BC has no critics"),
    }
}

fn discounted_return(rewards: &[f32], gamma: f64) -> f64 {
    rewards.iter().rev().fold(0.0, |acc, &r| f64::from(r) + gamma * acc)
}

/// Run the job to the end, or until `progress` breaks.
pub fn run_continuous_job(
    dataset: &ContinuousDataset,
    spec: &ContinuousJobSpec,
    seed: u64,
    progress: &mut dyn FnMut(ContinuousProgress) -> ControlFlow<()>,
) -> Result<ContinuousReport, Canceled> {
    let prepared = prepare(dataset, spec);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut eval_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_e7a1);
    let (od, ad) = (dataset.observation_dim, dataset.action_dim);
    let is_bc = spec.algorithm == ContinuousAlgorithm::Bc;
    let mut agent = (!is_bc).then(|| agent_for(spec, &prepared, &mut rng));
    let mut bc = is_bc.then(|| BehaviourModel::new(od, ad, spec.hidden, spec.learning_rate as f32, &mut rng));
    let policy_of = |agent: &Option<AcBopah>, bc: &Option<BehaviourModel>| ContinuousPolicy {
        actor: match (agent, bc) {
            (Some(a), _) => a.actor.clone(),
            (None, Some(b)) => b.net.clone(),
            _ => unreachable!("one of the two"),
        },
        observations: prepared.observations.clone(),
        max_action: prepared.max_action,
    };
    let mut curve = Vec::new();
    let mut evaluations = Vec::new();
    let mut hypergradient_steps = 0;
    let mut batch = Transitions::default();
    let mut grad = Vec::new();
    let report_every = (spec.steps / 200).clamp(1, 1000);
    let mut last_return = None;
    // Records a curve point (and an evaluation, returning its mean return).
    let mut record = |step: u64, agent: &Option<AcBopah>, bc: &Option<BehaviourModel>, rng: &mut ChaCha8Rng| {
        if let Some(a) = agent {
            let (critic, is) = a.validation_returns(&prepared.trajectories);
            let xi = a.alpha.xi();
            curve.push(ContinuousCurvePoint {
                step,
                critic_estimate: a.alpha.is_learned().then_some(critic),
                is_estimate: Some(is),
                xi_mean: Some(xi.iter().sum::<f64>() / xi.len() as f64),
            });
        }
        if let Some(version) = spec.environment {
            let (mean, se) = evaluate_on_pendulum(&policy_of(agent, bc), version, spec.eval_episodes, rng);
            evaluations.push(EvaluationPoint {
                step,
                mean_return: mean,
                std_error: se,
                episodes: spec.eval_episodes,
            });
            return Some(mean);
        }
        None
    };
    for step in 1..=spec.steps {
        match (&mut agent, &mut bc) {
            (Some(a), _) => {
                let (_, hyper) = a.step(&prepared.train, &prepared.valid, &prepared.trajectories, &mut rng);
                hypergradient_steps += usize::from(hyper.is_some());
            }
            (None, Some(b)) => {
                prepared.train.sample_into(spec.batch_size, &mut rng, &mut batch);
                b.train_step(&batch.observations, &batch.actions, &mut grad);
            }
            _ => unreachable!("one of the two"),
        }
        if step % spec.eval_interval == 0 || step == spec.steps {
            last_return = record(step, &agent, &bc, &mut eval_rng).or(last_return);
        }
        if step % report_every == 0 || step == spec.steps {
            let last_eval = last_return.map(|r: f64| format!(", return {r:.1}")).unwrap_or_default();
            let xi = agent
                .as_ref()
                .map(|a| {
                    let xi = a.alpha.xi();
                    format!(", mean xi {:.3}", xi.iter().sum::<f64>() / xi.len() as f64)
                })
                .unwrap_or_default();
            let message = format!("step {step}/{}{xi}{last_eval}", spec.steps);
            if progress(ContinuousProgress {
                step,
                steps: spec.steps,
                message,
            })
            .is_break()
            {
                return Err(Canceled);
            }
        }
    }
    let alpha = agent.as_ref().map(|a| LearnedAlpha {
        xi: a.alpha.xi(),
        features: match &a.features {
            AlphaFeatures::Rbf(f) => Some(f.clone()),
            AlphaFeatures::Constant => None,
        },
        hypergradient_steps,
    });
    Ok(ContinuousReport {
        policy: policy_of(&agent, &bc),
        alpha,
        validation_curve: curve,
        evaluations,
        train_episodes: prepared.train_episodes,
        validation_episodes: prepared.trajectories.len(),
        behaviour_validation_return: if prepared.trajectories.is_empty() {
            0.0
        } else {
            prepared
                .trajectories
                .iter()
                .map(|t| discounted_return(&t.rewards, spec.gamma))
                .sum::<f64>()
                / prepared.trajectories.len() as f64
        },
        steps: spec.steps,
    })
}
