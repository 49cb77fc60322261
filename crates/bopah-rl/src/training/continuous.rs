//! What a continuous-control job computes, as one function with no I/O: the paper's protocol
//! (§7.2 and the authors' code) on an uploaded dataset, with a progress callback that also carries
//! cancellation.
//!
//! Split by trajectory in stored order (the first 80% train, the last 20% validation; BC uses
//! all), observations standardised with the train mean and std (+1e-3), actions divided by
//! `max_action`, rewards raw; RBF centres by the cover tree over (up to 10^4 shuffled) train
//! observations; for KLAC and AC-BOPAH, the critics' bootstrap weights, one per sample and head
//! for the whole split. Every `eval_interval` steps: the validation-return estimates (valid critic and
//! clipped IS) and, for a known environment, the mean true return of `eval_episodes` episodes
//! under both yardsticks from the same start states (the mean action, and the best of n by the
//! policy's own critic where it has one). A checkpoint to resume from is taken in, new ones and
//! any checkpoint problems are handed out to the caller.

use std::collections::HashMap;
use std::ops::ControlFlow;

use rand::seq::SliceRandom;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::continuous::ContinuousDataset;
use crate::data::continuous_params::{default_centres, ContinuousAlgorithm, ContinuousJobSpec, Profile};
use crate::rl::continuous::ac_bopah::{
    AcBopah, AcBopahConfig, AlphaFeatures, CriticPenaltyBinding, HypergradientConfig, HypergradientProgress,
    Transitions, ValidationTrajectory,
};
use crate::rl::continuous::alpha::{AlphaBound, AlphaParameters};
use crate::rl::continuous::bcq::{Bcq, BcqConfig};
use crate::rl::continuous::bear::{Bear, BearConfig};
use crate::rl::continuous::behaviour_model::BehaviourModel;
use crate::rl::continuous::checkpoint::{self, CheckpointError, Checkpointed, StateViews};
use crate::rl::continuous::critic_values::{critic_values, spread_rows, CriticValues, ReturnBounds};
use crate::rl::continuous::ensemble::Bootstrap;
use crate::rl::continuous::features::RbfFeatures;
use crate::rl::continuous::matmul::flops;
use crate::rl::continuous::mlp::Mlp;
use crate::rl::continuous::policy::{CandidateRanking, ContinuousPolicy, PolicyHead, RankingRule, Standardiser};
use crate::rl::continuous::q_critics::ConstrainedBaselineConfig;
use crate::rl::continuous::subnormals::flush_subnormals;
use crate::rl::continuous::vae::VaeBc;
use crate::rl::continuous::validation_probe::ValidationProbe;
use crate::rl::envs::environment::Environment;
use crate::rl::envs::pendulum::Pendulum;
use crate::rl::fold_map::{FoldMap, Sequential};
use crate::rl::tabular::bopah::Canceled;
use crate::training::remaining_time::RemainingTime;

/// Candidate actions of KLAC's and AC-BOPAH's best-of-n rule (the authors' 10).
pub const AGENT_CANDIDATES: usize = 10;

/// Observations the cover tree sees at most.
pub const COVER_TREE_POINTS: usize = 10_000;

/// Longest wall time between two progress reports of a continuous run, in seconds.
pub const REPORT_SECONDS: f64 = 0.25;

/// A point of the validation-return curve, read at each evaluation step (BCQ's and BEAR's
/// points hold their critic's values only; BC and VAE-BC have none).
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
    /// How hard the critics' gradient penalty binds, at the first [`PENALTY_BINDING_ROWS`]
    /// samples of each critic's data (KLAC, AC-BOPAH; absent from records made before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gradient_penalty: Option<CriticPenaltyBinding>,
    /// The reward critic's Q heads (BCQ's and BEAR's Q heads) at [`CRITIC_VALUE_ROWS`]
    /// state-action pairs spread over its training data, against the range of returns its
    /// rewards allow ([`critic_values`]); absent for BC and VAE-BC, and from records made
    /// before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub critic_values: Option<CriticValues>,
}

/// Samples at which [`ContinuousCurvePoint::gradient_penalty`] is read.
pub const PENALTY_BINDING_ROWS: usize = 1000;

/// State-action pairs at which [`ContinuousCurvePoint::critic_values`] is read.
pub const CRITIC_VALUE_ROWS: usize = 1000;

/// A true evaluation in the environment, under both yardsticks from the same start states.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct EvaluationPoint {
    pub step: u64,
    /// Mean undiscounted return under the policy's primary yardstick: the best of its
    /// candidates ranked by its own critic where it has one (KLAC, AC-BOPAH: 10 draws from pi
    /// by the reward critic's mean Q; BCQ, BEAR: their own rule), else its mean action.
    pub mean_return: f64,
    pub std_error: f64,
    pub episodes: usize,
    /// The mean-action yardstick (`max_action tanh(mean)`; VAE-BC: `z = 0`; BCQ: perturbed).
    #[serde(default)]
    pub mean_action_return: Option<f64>,
    #[serde(default)]
    pub mean_action_std_error: Option<f64>,
    /// The best-of-n yardstick (none for BC and VAE-BC, which have no critic).
    #[serde(default)]
    pub best_of_n_return: Option<f64>,
    #[serde(default)]
    pub best_of_n_std_error: Option<f64>,
}

/// Mean and standard error of a true-return evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReturnEstimate {
    pub mean: f64,
    pub std_error: f64,
}

/// Both yardsticks of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    pub mean_action: ReturnEstimate,
    pub best_of_n: Option<ReturnEstimate>,
}

/// The learned alpha: features and parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedAlpha {
    pub xi: Vec<f64>,
    /// `None`: one global alpha.
    pub features: Option<RbfFeatures>,
    pub hypergradient_steps: usize,
    /// The end of its range at which the clip holds alpha with the final hypergradient (the
    /// validation probe's, at the trainer's LCB width) pointing further out: there the tuning
    /// stopped at the range, not where the validation signal levelled off.
    pub pressed_bound: Option<AlphaBound>,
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
    /// The checkpoint step this run resumed from.
    pub resumed_from: Option<u64>,
    /// AC-BOPAH: the validation signal read after the last step (valid critic and
    /// hypergradient at several LCB widths, weighted IS, effective trajectories); its
    /// [`ValidationProbe::trainer_hypergradient`] is eq. 18 at the final alpha, over every
    /// validation trajectory and state (not ascended).
    pub validation_probe: Option<ValidationProbe>,
}

/// Progress of a running job.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousProgress {
    pub step: u64,
    pub steps: u64,
    pub message: String,
    /// Seconds the run has left, its hypergradients included ([`RemainingTime`]); `None`
    /// before a step is measured.
    pub eta_seconds: Option<f64>,
}

struct Prepared {
    train: Transitions,
    valid: Transitions,
    trajectories: Vec<ValidationTrajectory>,
    observations: Standardiser,
    max_action: f32,
    train_episodes: usize,
}

/// The RNG stream the critics' bootstrap weights are drawn from (stream 0 trains).
const BOOTSTRAP_STREAM: u64 = 2;

fn prepare(dataset: &ContinuousDataset, spec: &ContinuousJobSpec, seed: u64) -> Prepared {
    let (od, ad) = (dataset.observation_dim, dataset.action_dim);
    let n = dataset.episodes.len();
    let n_train = if spec.algorithm.uses_all_data() {
        n
    } else {
        n - ((n as f64 * spec.validation_fraction).round() as usize).clamp(1, n - 1)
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
    let (mut train, mut valid) = (transitions(&dataset.episodes[..n_train]), transitions(valid_episodes));
    if !spec.algorithm.uses_all_data() && spec.details.bootstrap == Bootstrap::PerSample {
        // KLAC's and AC-BOPAH's critic heads: one bootstrap weight per sample and head, drawn
        // once for the whole split from a stream of its own (a resumed job draws the same).
        // Without them every minibatch draws its own (`Bootstrap::PerMinibatch`).
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(BOOTSTRAP_STREAM);
        train = train.with_bootstrap(spec.heads, &mut rng);
        valid = valid.with_bootstrap(spec.heads, &mut rng);
    }
    Prepared {
        train,
        valid,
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

/// Mean and standard error of the undiscounted return of one episode of `env` from each start
/// (the generator a reset draws that start from), acting by `act` (observation in, action in
/// the environment's units out).
fn returns_from<R: RngCore + Clone>(
    env: &mut dyn Environment,
    starts: &[R],
    mut act: impl FnMut(&[f32]) -> Vec<f32>,
) -> ReturnEstimate {
    let returns: Vec<f64> = starts
        .iter()
        .map(|start| {
            let (mut observation, mut total) = (env.reset(&mut start.clone()), 0.0);
            loop {
                let obs: Vec<f32> = observation.iter().map(|&x| x as f32).collect();
                let action: Vec<f64> = act(&obs).into_iter().map(f64::from).collect();
                let step = env.step(&action);
                total += step.reward;
                if step.terminal || step.timeout {
                    return total;
                }
                observation = step.observation;
            }
        })
        .collect();
    let s = crate::rl::metrics::summarise(&returns);
    ReturnEstimate {
        mean: s.mean,
        std_error: s.standard_error,
    }
}

/// The true return over `episodes` episodes of `env` under each yardstick, every yardstick
/// from the same start states (drawn first, one reset each, from `rng`), so that the two are
/// paired.
pub fn evaluate_in<R: Rng + Clone>(
    policy: &ContinuousPolicy,
    env: &mut dyn Environment,
    episodes: usize,
    rng: &mut R,
) -> Evaluation {
    let starts: Vec<R> = (0..episodes)
        .map(|_| {
            let start = rng.clone();
            env.reset(rng);
            start
        })
        .collect();
    let mean_action = returns_from(env, &starts, |obs| policy.mean_action(obs, &mut *rng));
    let best_of_n = policy
        .ranking
        .is_some()
        .then(|| returns_from(env, &starts, |obs| policy.best_of_n(obs, &mut *rng).expect("a ranking")));
    Evaluation { mean_action, best_of_n }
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
            states: spec.hypergradient_states,
            learning_rate: spec.alpha_learning_rate,
            weights: spec.importance_weights(),
            dep_gradient_scale: spec.details.dep_gradient_scale(),
            ..HypergradientConfig::default()
        },
        kl_total_loss: spec.details.kl_total_loss(),
        valid_conservatism: spec.valid_conservatism as f32,
        ..AcBopahConfig::default()
    };
    let parameters = |profile: Profile, d: usize| match profile {
        Profile::Paper => AlphaParameters::Log {
            log_xi: vec![spec.alpha_init.unwrap_or(1e2).ln(); d],
            bounds: None,
        },
        Profile::Reference => AlphaParameters::Reference {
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
            let features = RbfFeatures::fit(&points, od, centres.unwrap_or_else(|| default_centres(od)));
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
        _ => unreachable!("the baselines without alpha are built by run_continuous_job"),
    }
}

/// BCQ's and BEAR's shared settings from a job spec.
fn constrained_baseline(spec: &ContinuousJobSpec, vae_hidden: usize, candidates: usize) -> ConstrainedBaselineConfig {
    ConstrainedBaselineConfig {
        hidden: spec.hidden,
        vae_hidden,
        gamma: spec.gamma as f32,
        learning_rate: spec.learning_rate as f32,
        batch: spec.batch_size,
        heads: spec.heads,
        candidates,
        ..ConstrainedBaselineConfig::default()
    }
}

fn discounted_return(rewards: &[f32], gamma: f64) -> f64 {
    rewards.iter().rev().fold(0.0, |acc, &r| f64::from(r) + gamma * acc)
}

/// What is being trained.
enum Trainee {
    Agent(Box<AcBopah>),
    Bc(Box<BehaviourModel>),
    Vae(Box<VaeBc>),
    Bcq(Box<Bcq>),
    Bear(Box<Bear>),
}

impl Checkpointed for Trainee {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        match self {
            Trainee::Agent(a) => a.views(prefix, out),
            Trainee::Bc(b) => b.views(&format!("{prefix}bc"), out),
            Trainee::Vae(v) => v.views(&format!("{prefix}vae"), out),
            Trainee::Bcq(b) => b.views(&format!("{prefix}bcq."), out),
            Trainee::Bear(b) => b.views(&format!("{prefix}bear."), out),
        }
    }
}

impl Trainee {
    fn agent(&self) -> Option<&AcBopah> {
        match self {
            Trainee::Agent(a) => Some(a),
            _ => None,
        }
    }

    /// The Q heads of the critic that estimates the reward's return: the reward critic's of
    /// KLAC and AC-BOPAH, BCQ's and BEAR's own; none for BC and VAE-BC.
    fn reward_q_heads(&self) -> Option<&[Mlp]> {
        match self {
            Trainee::Agent(a) => Some(&a.reward.q.heads),
            Trainee::Bcq(b) => Some(&b.critics.q.heads),
            Trainee::Bear(b) => Some(&b.critics.q.heads),
            Trainee::Bc(_) | Trainee::Vae(_) => None,
        }
    }

    /// The served network, what it computes, and how candidates are ranked (BCQ, BEAR).
    fn policy_parts(&self) -> (&Mlp, PolicyHead, Option<CandidateRanking>) {
        let decoder = |v: &VaeBc| PolicyHead::VaeDecoder {
            latent_dim: v.latent_dim,
        };
        match self {
            // The authors' acting rule: 10 draws from pi ranked by the reward critic's mean Q.
            Trainee::Agent(a) => (
                &a.actor,
                PolicyHead::TanhGaussian,
                Some(CandidateRanking {
                    critic: a.reward.q.heads[0].clone(),
                    more_critics: a.reward.q.heads[1..].to_vec(),
                    candidates: AGENT_CANDIDATES,
                    perturbation: None,
                    rule: RankingRule::BestOfN,
                }),
            ),
            Trainee::Bc(b) => (&b.net, PolicyHead::TanhGaussian, None),
            Trainee::Vae(v) => (&v.decoder, decoder(v), None),
            Trainee::Bcq(b) => (
                &b.vae.decoder,
                decoder(&b.vae),
                Some(CandidateRanking {
                    critic: b.critics.q.heads[0].clone(),
                    more_critics: Vec::new(),
                    candidates: b.config.shared.candidates,
                    perturbation: Some((b.perturbation.clone(), b.config.phi)),
                    rule: RankingRule::PolicyOwn,
                }),
            ),
            Trainee::Bear(b) => (
                &b.actor,
                PolicyHead::TanhGaussian,
                Some(CandidateRanking {
                    critic: b.critics.q.heads[0].clone(),
                    more_critics: Vec::new(),
                    candidates: b.config.shared.candidates,
                    perturbation: None,
                    rule: RankingRule::PolicyOwn,
                }),
            ),
        }
    }
}

/// The training loop's own state (checkpointed as JSON).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct LoopState {
    step: u64,
    curve: Vec<ContinuousCurvePoint>,
    evaluations: Vec<EvaluationPoint>,
    hypergradient_steps: usize,
    last_return: Option<f64>,
}

/// The `format` metadata of a job checkpoint.
pub const CHECKPOINT_FORMAT: &str = "bopah.continuous-checkpoint.v1";

fn metadata_json<T: serde::de::DeserializeOwned>(m: &HashMap<String, String>, key: &str) -> Result<T, CheckpointError> {
    m.get(key)
        .and_then(|v| serde_json::from_str(v).ok())
        .ok_or_else(|| CheckpointError::Metadata(key.into()))
}

fn to_json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// The checkpoint of a running job.
fn save_checkpoint(
    trainee: &mut Trainee,
    state: &LoopState,
    rngs: (&ChaCha8Rng, &ChaCha8Rng),
    fingerprint: &str,
) -> Result<Vec<u8>, CheckpointError> {
    let mut m = HashMap::new();
    m.insert("format".into(), CHECKPOINT_FORMAT.into());
    m.insert("job.spec".into(), fingerprint.into());
    m.insert("job.loop".into(), to_json(state));
    m.insert("job.rng".into(), rngs.0.get_word_pos().to_string());
    m.insert("job.eval_rng".into(), rngs.1.get_word_pos().to_string());
    if let Trainee::Agent(a) = trainee {
        m.insert("job.alpha".into(), to_json(&a.alpha));
        m.insert("job.ascent".into(), to_json(&a.ascent));
    }
    checkpoint::save(trainee, m)
}

/// Hand `checkpoints.sink` the checkpoint of `step`, or tell `checkpoints.problems` why there
/// is none.
fn hand_checkpoint(checkpoints: &mut Checkpointing, step: u64, bytes: Result<Vec<u8>, CheckpointError>) {
    match bytes {
        Ok(bytes) => {
            if let Some(sink) = checkpoints.sink.as_mut() {
                sink(step, bytes);
            }
        }
        Err(error) => {
            if let Some(tell) = checkpoints.problems.as_mut() {
                tell(CheckpointProblem::NotWritten { step, error });
            }
        }
    }
}

/// Restore a job from its checkpoint; the trainee is left as built if it does not fit.
fn restore_checkpoint(
    trainee: &mut Trainee,
    bytes: &[u8],
    rngs: (&mut ChaCha8Rng, &mut ChaCha8Rng),
    fingerprint: &str,
) -> Result<LoopState, CheckpointError> {
    let (_, header) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| CheckpointError::Format(e.to_string()))?;
    let m = header.metadata().clone().unwrap_or_default();
    if m.get("format").map(String::as_str) != Some(CHECKPOINT_FORMAT)
        || m.get("job.spec").map(String::as_str) != Some(fingerprint)
    {
        return Err(CheckpointError::Metadata("job.spec".into()));
    }
    let state: LoopState = metadata_json(&m, "job.loop")?;
    let word = |k: &str| -> Result<u128, CheckpointError> {
        m.get(k)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| CheckpointError::Metadata(k.into()))
    };
    let (rng, eval_rng) = (word("job.rng")?, word("job.eval_rng")?);
    let alpha = match trainee {
        Trainee::Agent(_) => Some((metadata_json(&m, "job.alpha")?, metadata_json(&m, "job.ascent")?)),
        _ => None,
    };
    checkpoint::restore(trainee, bytes)?;
    if let (Trainee::Agent(a), Some((alpha, ascent))) = (trainee, alpha) {
        a.alpha = alpha;
        a.ascent = ascent;
    }
    rngs.0.set_word_pos(rng);
    rngs.1.set_word_pos(eval_rng);
    Ok(state)
}

/// The evaluations a job's checkpoint has recorded so far (to report an unfinished run without
/// resuming it).
pub fn checkpoint_evaluations(bytes: &[u8]) -> Result<Vec<EvaluationPoint>, CheckpointError> {
    let (_, header) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| CheckpointError::Format(e.to_string()))?;
    let m = header.metadata().clone().unwrap_or_default();
    if m.get("format").map(String::as_str) != Some(CHECKPOINT_FORMAT) {
        return Err(CheckpointError::Metadata("format".into()));
    }
    Ok(metadata_json::<LoopState>(&m, "job.loop")?.evaluations)
}

/// How a run starts and where its checkpoints go.
#[derive(Default)]
pub struct Checkpointing<'a> {
    /// A checkpoint of this very job to resume from.
    pub resume: Option<Vec<u8>>,
    /// Receives `(step, checkpoint)` every `checkpoint_interval` steps.
    pub sink: Option<&'a mut dyn FnMut(u64, Vec<u8>)>,
    /// Told of a checkpoint to resume from that does not fit this job (the run starts over), or
    /// of one that could not be written (the run goes on).
    pub problems: Option<&'a mut dyn FnMut(CheckpointProblem)>,
    /// Asked after every step but the last: when it answers true, the run hands `sink` a
    /// checkpoint of that step (unless it just did) and ends as [`Canceled`], so that a
    /// process asked to stop (a benchmark at the end of a session) loses no step. Where
    /// `progress` breaks and `stop` answers true, the run hands over the checkpoint of the step
    /// it is at, or, inside a hypergradient, of the step before it: no checkpoint holds a
    /// half-taken step.
    pub stop: Option<&'a dyn Fn() -> bool>,
}

/// What went wrong with a checkpoint, for the caller to log.
#[derive(Debug)]
pub enum CheckpointProblem {
    /// The checkpoint given to resume from does not fit; the run started from step 0.
    Refused(CheckpointError),
    /// The checkpoint at this step could not be serialised.
    NotWritten { step: u64, error: CheckpointError },
}

/// Run the job to the end (from its checkpoint, if one is given and fits), or until
/// `progress` breaks.
///
/// `progress` is called every `steps / 200` steps (at most 1,000) and at least every
/// [`REPORT_SECONDS`].
pub fn run_continuous_job(
    dataset: &ContinuousDataset,
    spec: &ContinuousJobSpec,
    seed: u64,
    progress: &mut dyn FnMut(ContinuousProgress) -> ControlFlow<()>,
    checkpoints: Checkpointing,
) -> Result<ContinuousReport, Canceled> {
    run_continuous_job_with(&Sequential, dataset, spec, seed, progress, checkpoints)
}

/// [`run_continuous_job`] with the independent pieces of each step (critic heads, validation
/// trajectories; see [`crate::rl::fold_map`]) run by `map`: the caller's threads, sized by
/// [`ContinuousJobSpec::threads`]. The numbers are the same for every map.
pub fn run_continuous_job_with(
    map: &impl FoldMap,
    dataset: &ContinuousDataset,
    spec: &ContinuousJobSpec,
    seed: u64,
    progress: &mut dyn FnMut(ContinuousProgress) -> ControlFlow<()>,
    checkpoints: Checkpointing,
) -> Result<ContinuousReport, Canceled> {
    run_continuous_job_in(map, None, dataset, spec, seed, progress, checkpoints)
}

/// [`run_continuous_job_with`], evaluated in `evaluation` where one is given (an environment
/// the caller built, such as a MuJoCo task), else in the spec's `environment`, if any.
pub fn run_continuous_job_in(
    map: &impl FoldMap,
    evaluation: Option<&mut dyn Environment>,
    dataset: &ContinuousDataset,
    spec: &ContinuousJobSpec,
    seed: u64,
    progress: &mut dyn FnMut(ContinuousProgress) -> ControlFlow<()>,
    mut checkpoints: Checkpointing,
) -> Result<ContinuousReport, Canceled> {
    let mut pendulum = spec.environment.map(|v| Pendulum::at(v, 0.0, 0.0));
    let mut evaluation: Option<&mut dyn Environment> = match evaluation {
        Some(env) => Some(env),
        None => pendulum.as_mut().map(|p| p as &mut dyn Environment),
    };
    // Adam moments of zero-gradient weights otherwise stick at subnormals (see `subnormals`).
    let _flushed = flush_subnormals();
    let prepared = prepare(dataset, spec, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut eval_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_e7a1);
    let (od, ad) = (dataset.observation_dim, dataset.action_dim);
    let mut trainee = match spec.algorithm {
        ContinuousAlgorithm::Bc => Trainee::Bc(Box::new(BehaviourModel::new(
            od,
            ad,
            spec.hidden,
            spec.learning_rate as f32,
            &mut rng,
        ))),
        ContinuousAlgorithm::VaeBc => Trainee::Vae(Box::new(VaeBc::new(
            od,
            ad,
            spec.hidden,
            spec.learning_rate as f32,
            &mut rng,
        ))),
        ContinuousAlgorithm::Bcq {
            phi,
            vae_hidden,
            candidates,
        } => Trainee::Bcq(Box::new(Bcq::new(
            od,
            ad,
            BcqConfig {
                shared: constrained_baseline(spec, vae_hidden, candidates),
                phi: phi as f32,
            },
            &mut rng,
        ))),
        ContinuousAlgorithm::Bear {
            vae_hidden,
            candidates,
            mmd_samples,
            mmd_sigma,
            mmd_threshold,
            warm_start,
            lagrange_learning_rate,
        } => Trainee::Bear(Box::new(Bear::new(
            od,
            ad,
            BearConfig {
                shared: constrained_baseline(spec, vae_hidden, candidates),
                mmd_samples,
                mmd_sigma: mmd_sigma as f32,
                mmd_threshold: mmd_threshold as f32,
                warm_start,
                lagrange_learning_rate: lagrange_learning_rate as f32,
                ..BearConfig::default()
            },
            &mut rng,
        ))),
        _ => Trainee::Agent(Box::new(agent_for(spec, &prepared, &mut rng))),
    };
    let fingerprint = spec.fingerprint(seed);
    let mut state = LoopState::default();
    let mut resumed_from = None;
    if let Some(bytes) = &checkpoints.resume {
        match restore_checkpoint(&mut trainee, bytes, (&mut rng, &mut eval_rng), &fingerprint) {
            Ok(s) => {
                resumed_from = Some(s.step);
                state = s;
            }
            Err(e) => {
                if let Some(tell) = checkpoints.problems.as_mut() {
                    tell(CheckpointProblem::Refused(e));
                }
            }
        }
    }
    let policy_of = |t: &Trainee| {
        let (actor, head, ranking) = t.policy_parts();
        ContinuousPolicy {
            actor: actor.clone(),
            head,
            observations: prepared.observations.clone(),
            max_action: prepared.max_action,
            ranking,
        }
    };
    // The rows at which the critic's values are read, and the returns the rewards allow.
    let value_rows = {
        let t = &prepared.train;
        let picked = spread_rows(t.rewards.len(), CRITIC_VALUE_ROWS);
        let sa = t.state_action_rows(&picked);
        ReturnBounds::of_rewards(&t.rewards, spec.gamma).map(|bounds| (sa, picked.len(), bounds))
    };
    let read_critic_values = |t: &Trainee| {
        let (sa, rows, bounds) = value_rows.as_ref()?;
        critic_values(t.reward_q_heads()?, sa, *rows, *bounds)
    };
    let mut batch = Transitions::default();
    let mut grad = Vec::new();
    // Progress (and the caller's chance to stop the run) every `report_every` steps, and at
    // least every `REPORT_SECONDS` of wall time, so that a slow step size still gives a moving
    // bar and a prompt cancel. Only the reports depend on the clock, never the arithmetic.
    let report_every = (spec.steps / 200).clamp(1, 1000);
    let mut last_report = std::time::Instant::now();
    // The time left, from this attempt's steps and the hypergradients still due.
    let mut remaining = RemainingTime::default();
    let (schedule, hypergradient_flops) = trainee
        .agent()
        .filter(|a| a.alpha.is_learned() && !prepared.trajectories.is_empty())
        .map_or((None, 0), |a| {
            (
                Some(a.config.hypergradient.clone()),
                a.hypergradient_flops(&prepared.trajectories),
            )
        });
    // The hypergradients still due after `step`, and the end-of-run validation probe, which
    // draws the critics at every validation state as one hypergradient does.
    let hypergradients_after = |step: u64| {
        schedule
            .as_ref()
            .map_or(0, |h| h.due_by(spec.steps) - h.due_by(step) + 1)
    };
    let mut eta_seconds = None;
    // Whether a stop is asked for now (a process shutting down), and whether the step after
    // `step` takes a hypergradient.
    let stop = checkpoints.stop;
    let stop_asked = || stop.is_some_and(|stop| stop());
    let takes_hypergradient = |step: u64| schedule.as_ref().is_some_and(|h| h.due_by(step) > h.due_by(step - 1));
    while state.step < spec.steps {
        // A stop asked for during a hypergradient (tens of seconds; it reports between its
        // pieces) drops the half-taken step: the checkpoint handed over then is the one of the
        // step before, taken here.
        let before_hypergradient =
            (stop.is_some() && checkpoints.sink.is_some() && state.step > 0 && takes_hypergradient(state.step + 1))
                .then(|| save_checkpoint(&mut trainee, &state, (&rng, &eval_rng), &fingerprint));
        state.step += 1;
        let step = state.step;
        let (started, flops_before) = (std::time::Instant::now(), flops());
        let mut took_hypergradient = false;
        match &mut trainee {
            Trainee::Agent(a) => {
                // A hypergradient takes tens of seconds: it reports between its pieces, and a
                // stop there drops the half-taken step (no checkpoint is written after it).
                // The ETA falls with the pieces: the rest of this hypergradient at its own pace,
                // then what is due after this step.
                let after = (spec.steps - step, hypergradients_after(step));
                let mut between = |h: HypergradientProgress| {
                    last_report = std::time::Instant::now();
                    let elapsed = started.elapsed().as_secs_f64();
                    progress(ContinuousProgress {
                        step,
                        steps: spec.steps,
                        message: format!(
                            "step {step}/{}: hypergradient, {} of {} validation trajectories",
                            spec.steps, h.done, h.total
                        ),
                        eta_seconds: remaining
                            .eta_during_hypergradient(after, elapsed, (h.done, h.total))
                            .or(eta_seconds),
                    })
                };
                let stepped = a.step_interruptible(
                    map,
                    &prepared.train,
                    &prepared.valid,
                    &prepared.trajectories,
                    &mut rng,
                    &mut between,
                );
                let ControlFlow::Continue((_, hyper)) = stepped else {
                    if let Some(bytes) = before_hypergradient.filter(|_| stop_asked()) {
                        hand_checkpoint(&mut checkpoints, step - 1, bytes);
                    }
                    return Err(Canceled);
                };
                took_hypergradient = hyper.is_some();
                state.hypergradient_steps += usize::from(took_hypergradient);
            }
            Trainee::Bc(b) => {
                prepared.train.sample_into(spec.batch_size, &mut rng, &mut batch);
                b.train_step(&batch.observations, &batch.actions, &mut grad);
            }
            Trainee::Vae(v) => {
                prepared.train.sample_into(spec.batch_size, &mut rng, &mut batch);
                v.train_step(&batch.observations, &batch.actions, &mut rng);
            }
            Trainee::Bcq(b) => {
                b.step(&prepared.train, &mut rng);
            }
            Trainee::Bear(b) => {
                b.step(&prepared.train, &mut rng);
            }
        }
        if step % spec.eval_interval == 0 || step == spec.steps {
            if let Some(a) = trainee.agent() {
                let (critic, is) = a.validation_returns(&prepared.trajectories);
                let xi = a.alpha.xi();
                state.curve.push(ContinuousCurvePoint {
                    step,
                    critic_estimate: a.alpha.is_learned().then_some(critic),
                    is_estimate: Some(is),
                    xi_mean: Some(xi.iter().sum::<f64>() / xi.len() as f64),
                    gradient_penalty: Some(a.penalty_binding(&prepared.train, &prepared.valid, PENALTY_BINDING_ROWS)),
                    critic_values: read_critic_values(&trainee),
                });
            } else if let Some(values) = read_critic_values(&trainee) {
                // BCQ and BEAR: no validation estimates, the critic's values only.
                state.curve.push(ContinuousCurvePoint {
                    step,
                    critic_estimate: None,
                    is_estimate: None,
                    xi_mean: None,
                    gradient_penalty: None,
                    critic_values: Some(values),
                });
            }
            if let Some(env) = evaluation.as_deref_mut() {
                let e = evaluate_in(&policy_of(&trainee), env, spec.eval_episodes, &mut eval_rng);
                let primary = e.best_of_n.unwrap_or(e.mean_action);
                state.evaluations.push(EvaluationPoint {
                    step,
                    mean_return: primary.mean,
                    std_error: primary.std_error,
                    episodes: spec.eval_episodes,
                    mean_action_return: Some(e.mean_action.mean),
                    mean_action_std_error: Some(e.mean_action.std_error),
                    best_of_n_return: e.best_of_n.map(|b| b.mean),
                    best_of_n_std_error: e.best_of_n.map(|b| b.std_error),
                });
                state.last_return = Some(primary.mean);
            }
        }
        let stopping = step < spec.steps && stop_asked();
        let due = spec.checkpoint_interval > 0 && step % spec.checkpoint_interval == 0;
        if (due || stopping) && step < spec.steps && checkpoints.sink.is_some() {
            let bytes = save_checkpoint(&mut trainee, &state, (&rng, &eval_rng), &fingerprint);
            hand_checkpoint(&mut checkpoints, step, bytes);
        }
        if stopping {
            return Err(Canceled);
        }
        remaining.record(
            started.elapsed().as_secs_f64(),
            flops() - flops_before,
            took_hypergradient,
        );
        eta_seconds = remaining.eta(spec.steps - step, hypergradients_after(step), hypergradient_flops);
        if step % report_every == 0 || step == spec.steps || last_report.elapsed().as_secs_f64() >= REPORT_SECONDS {
            last_report = std::time::Instant::now();
            let last_eval = state
                .last_return
                .map(|r| format!(", return {r:.1}"))
                .unwrap_or_default();
            let xi = trainee
                .agent()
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
                eta_seconds,
            })
            .is_break()
            {
                // The stop may have been asked for after the check above (a service's progress
                // callback breaks on shutdown too): this step's checkpoint, unless just written.
                if step < spec.steps && !due && stop_asked() && checkpoints.sink.is_some() {
                    let bytes = save_checkpoint(&mut trainee, &state, (&rng, &eval_rng), &fingerprint);
                    hand_checkpoint(&mut checkpoints, step, bytes);
                }
                return Err(Canceled);
            }
        }
    }
    let validation_probe = trainee
        .agent()
        .filter(|a| a.alpha.is_learned() && !prepared.trajectories.is_empty())
        .map(|a| a.validation_probe(&prepared.trajectories, &mut rng));
    let alpha = trainee.agent().map(|a| LearnedAlpha {
        xi: a.alpha.xi(),
        features: match &a.features {
            AlphaFeatures::Rbf(f) => Some(f.clone()),
            AlphaFeatures::Constant => None,
        },
        hypergradient_steps: state.hypergradient_steps,
        pressed_bound: validation_probe
            .as_ref()
            .and_then(ValidationProbe::trainer_hypergradient)
            .and_then(|d_xi| a.alpha.pressed_bound(d_xi)),
    });
    Ok(ContinuousReport {
        policy: policy_of(&trainee),
        alpha,
        validation_curve: state.curve,
        evaluations: state.evaluations,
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
        resumed_from,
        validation_probe,
    })
}
