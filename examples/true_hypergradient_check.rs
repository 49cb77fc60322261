//! Is the valid critic what turns AC-BOPAH's hypergradient around? (Issue 12 §4.1: "find out
//! why ... critic error".) The continuous Figure 1 found the hypergradient negative at every
//! alpha, while the true return (by the mean action) rises from alpha 1 to 10. This check
//! trains single-alpha AC-BOPAH with alpha frozen (as `bench alpha-sweep-continuous` does) on
//! Figure 2's Pendulum data (SAC of 7,000 steps, 1,000 episodes), then at each alpha measures:
//!
//! - the true return of the policy itself, the stochastic `pi` that the hypergradient
//!   differentiates (sampled actions), beside the mean action and the best of 10;
//! - the hypergradient the trainer would take (the end-of-run probe: the valid critic, along the
//!   validation trajectories with clipped importance weights, eq. 17-18);
//! - the effective number of validation trajectories behind the validation signal (the probe's
//!   `(sum w)^2 / sum w^2` of the full-trajectory density ratios): how far `pi` is from the
//!   validation data;
//! - the true hypergradient, eq. 17 with the true `Q^pi` in place of the valid critic, in its
//!   on-policy form: `d J / d alpha = sum_t gamma^t E_{s_t ~ pi}[-Cov_{a ~ pi}[Q_r(s_t, a),
//!   Q^pi(s_t, a)] / alpha^2]`, where `pi ∝ mu exp(Q_r / alpha + Q_kl)` is the policy the actor
//!   fits (so `d log pi / d alpha = -(Q_r - E Q_r) / alpha^2`) and `Q_r` is the reward critic's
//!   LCB over its heads. `Q^pi(s, a)` is a Monte Carlo estimate: the Pendulum state recovered
//!   from the observation, the action, then `pi`'s own sampled actions, discounted with gamma
//!   0.99 over `HORIZON` steps, averaged over `ROLLOUTS` rollouts. The states are those of
//!   `pi`'s own episodes, every `STRIDE`-th step, weighted by `STRIDE gamma^t`.
//!
//! With the true `Q^pi` the formula is the exact derivative of the discounted return of the
//! Boltzmann policy. If it is positive where the valid critic's is negative, the valid critic's
//! error is what points alpha down.
//!
//! `cargo run --release --example true_hypergradient_check -- [STEPS] [ALPHAS] [SEEDS] [PARAMS]
//! [EPISODES]` (defaults 50000, 1,3,10,30, 0, `{}` and 10); prints one JSON object per seed and
//! alpha. `PARAMS` is a JSON object of job parameters added to the run's (for example
//! `{"valid_conservatism": 10}`; the runs are at the authors' `lipschitz: 30`, as the benchmarks
//! are, unless it says otherwise); `EPISODES` is the number of on-policy episodes of the true
//! hypergradient (0 skips it: with alpha frozen, a parameter of the valid critic alone leaves
//! the policy, its returns and the true hypergradient as they were, bit for bit).

use std::ops::ControlFlow;

use bopah::rl::continuous::ensemble::vector_lower_confidence_bound;
use bopah::rl::continuous::mlp::MlpTape;
use bopah::rl::continuous::policy::ContinuousPolicy;
use bopah::rl::envs::pendulum::{Pendulum, PendulumVersion};
use bopah::rl::metrics::summarise;
use bopah::training::continuous::{run_continuous_job, Checkpointing};
use bopah::vocabulary::Algorithm;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

const GAMMA: f64 = 0.99;
/// Monte Carlo horizon of one `Q^pi` rollout (gamma^300 = 0.05).
const HORIZON: usize = 300;
/// Rollouts per action.
const ROLLOUTS: usize = 4;
/// Policy actions per state (as the trainer's hypergradient draws).
const ACTIONS: usize = 20;
/// One state in `STRIDE` of each on-policy episode.
const STRIDE: usize = 10;
/// On-policy episodes whose states the true hypergradient averages over, by default.
const EPISODES: usize = 10;

fn env_at(obs: &[f64; 3]) -> Pendulum {
    Pendulum::at(PendulumVersion::V1, obs[1].atan2(obs[0]), obs[2])
}

fn as_f32(obs: &[f64; 3]) -> Vec<f32> {
    obs.iter().map(|&x| x as f32).collect()
}

/// The reward critic's LCB (mean - 1 std over its heads) of `a` (environment units) at `obs`.
fn reward_lcb(policy: &ContinuousPolicy, obs: &[f32], a: f32) -> f64 {
    let ranking = policy.ranking.as_ref().expect("AC-BOPAH ranks by its reward critic");
    let mut sa = policy.observations.apply(obs);
    sa.push(a / policy.max_action);
    let mut tape = MlpTape::default();
    let heads: Vec<f32> = std::iter::once(&ranking.critic)
        .chain(&ranking.more_critics)
        .map(|h| h.forward(&sa, 1, &mut tape)[0])
        .collect();
    f64::from(vector_lower_confidence_bound(&heads, heads.len(), 1, 1.0)[0])
}

/// `pi`'s sampled action at `env`'s state.
fn sampled(policy: &ContinuousPolicy, env: &Pendulum, rng: &mut ChaCha8Rng) -> f32 {
    policy.act(&as_f32(&env.observation()), true, rng).action[0]
}

/// A Monte Carlo `Q^pi(s, a)`: `a` at `s`, then `pi`, discounted over [`HORIZON`] steps.
fn q_pi(policy: &ContinuousPolicy, mut env: Pendulum, a: f32, rng: &mut ChaCha8Rng) -> f64 {
    let mut total = env.step(f64::from(a)).reward;
    let mut discount = GAMMA;
    for _ in 1..HORIZON {
        let u = sampled(policy, &env, rng);
        total += discount * env.step(f64::from(u)).reward;
        discount *= GAMMA;
    }
    total
}

/// Unbiased sample covariance.
fn covariance(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum::<f64>() / (n - 1.0)
}

/// Undiscounted 200-step returns of `act` over `episodes` start states.
fn returns(episodes: usize, seed: u64, mut act: impl FnMut(&Pendulum, &mut ChaCha8Rng) -> f32) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let totals: Vec<f64> = (0..episodes)
        .map(|_| {
            let mut env = Pendulum::reset(PendulumVersion::V1, &mut rng);
            (0..200)
                .map(|_| {
                    let u = act(&env, &mut rng);
                    env.step(f64::from(u)).reward
                })
                .sum()
        })
        .collect();
    let s = summarise(&totals);
    (s.mean, s.standard_error)
}

fn main() {
    let mut args = std::env::args().skip(1);
    let steps: u64 = args.next().map_or(50_000, |s| s.parse().expect("STEPS"));
    let alphas: Vec<f64> = args.next().map_or(vec![1.0, 3.0, 10.0, 30.0], |s| {
        s.split(',').map(|a| a.parse().expect("ALPHAS")).collect()
    });
    let seeds: Vec<u64> = args
        .next()
        .map_or(vec![0], |s| s.split(',').map(|a| a.parse().expect("SEEDS")).collect());
    let extra: serde_json::Map<String, serde_json::Value> = args.next().map_or_else(Default::default, |s| {
        serde_json::from_str(&s).expect("PARAMS: a JSON object")
    });
    let episodes: usize = args.next().map_or(EPISODES, |s| s.parse().expect("EPISODES"));
    let data = bopah::rl::continuous::behaviour_data::behaviour_episodes(PendulumVersion::V1, 7000, 1000, 0);
    let dataset = bopah::data::continuous::ContinuousDataset::from_collected(&data.episodes);
    for (seed, alpha) in seeds.iter().flat_map(|&s| alphas.iter().map(move |&a| (s, a))) {
        let started = std::time::Instant::now();
        let mut params = json!({"profile": "paper", "alpha_init": alpha, "hypergradient_warmup": steps + 1,
                                "steps": steps, "environment": "pendulum-v1", "max_action": 2.0,
                                "eval_interval": steps, "eval_episodes": 30, "lipschitz": 30});
        params.as_object_mut().expect("an object").extend(extra.clone());
        let spec = bopah::data::continuous_params::continuous_job_spec(Algorithm::AcBopahSingle, &params, 1000)
            .expect("a valid job");
        let checkpoints = Checkpointing {
            resume: None,
            sink: None,
            ..Default::default()
        };
        let report = run_continuous_job(&dataset, &spec, seed, &mut |_| ControlFlow::Continue(()), checkpoints)
            .expect("not canceled");
        let last = report.evaluations.last().expect("an evaluation").clone();
        let probe = report
            .validation_probe
            .as_ref()
            .expect("AC-BOPAH probes its valid critic");
        let trainer_reading = probe
            .readings
            .iter()
            .find(|r| r.kappa == probe.trainer_kappa)
            .expect("the trainer's kappa is read");
        let policy = &report.policy;
        let (sampled_return, sampled_se) = returns(30, 7 + seed, |env, rng| sampled(policy, env, rng));

        // The true hypergradient on pi's own states.
        let mut rng = ChaCha8Rng::seed_from_u64(11 + seed);
        let (mut per_episode_true, mut per_episode_agree) = (Vec::new(), Vec::new());
        let mut correlations = Vec::new();
        for _ in 0..episodes {
            let mut env = Pendulum::reset(PendulumVersion::V1, &mut rng);
            let (mut chi_true, mut chi_agree) = (0.0, 0.0);
            for t in 0..200 {
                if t % STRIDE == 0 {
                    let obs = env.observation();
                    let o = as_f32(&obs);
                    let actions: Vec<f32> = (0..ACTIONS).map(|_| policy.act(&o, true, &mut rng).action[0]).collect();
                    let q_r: Vec<f64> = actions.iter().map(|&a| reward_lcb(policy, &o, a)).collect();
                    let q_true: Vec<f64> = actions
                        .iter()
                        .map(|&a| {
                            (0..ROLLOUTS)
                                .map(|_| q_pi(policy, env_at(&obs), a, &mut rng))
                                .sum::<f64>()
                                / ROLLOUTS as f64
                        })
                        .collect();
                    let weight = STRIDE as f64 * GAMMA.powi(t as i32) / (alpha * alpha);
                    let cov = covariance(&q_r, &q_true);
                    let var = covariance(&q_r, &q_r);
                    chi_true -= weight * cov;
                    chi_agree -= weight * var;
                    let var_true = covariance(&q_true, &q_true);
                    if var > 0.0 && var_true > 0.0 {
                        correlations.push(cov / (var * var_true).sqrt());
                    }
                }
                let u = sampled(policy, &env, &mut rng);
                env.step(f64::from(u));
            }
            per_episode_true.push(chi_true);
            per_episode_agree.push(chi_agree);
        }
        // Absent (null) where the true hypergradient was skipped.
        let mean_se = |v: &[f64]| {
            (!v.is_empty())
                .then(|| summarise(v))
                .map(|s| (s.mean, s.standard_error))
        };
        let (t, g, c) = (
            mean_se(&per_episode_true),
            mean_se(&per_episode_agree),
            mean_se(&correlations),
        );
        println!(
            "{}",
            json!({
                "alpha": alpha, "seed": seed, "steps": steps, "params": extra,
                "return_sampled": sampled_return, "return_sampled_se": sampled_se,
                "return_mean_action": last.mean_action_return, "return_mean_action_se": last.mean_action_std_error,
                "return_best_of_10": last.best_of_n_return, "return_best_of_10_se": last.best_of_n_std_error,
                "valid_critic_value": trainer_reading.value,
                "effective_trajectories": probe.effective_trajectories,
                "validation_trajectories": probe.trajectories,
                "hypergradient_valid_critic": trainer_reading.hypergradient[0],
                "hypergradient_true": t.map(|x| x.0), "hypergradient_true_se": t.map(|x| x.1),
                "hypergradient_if_critics_agreed": g.map(|x| x.0),
                "corr_reward_critic_true_q": c.map(|x| x.0), "corr_se": c.map(|x| x.1),
                "seconds": started.elapsed().as_secs_f64(),
            })
        );
    }
}
