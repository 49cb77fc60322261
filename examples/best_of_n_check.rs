//! Does the reward critic rank actions? KLAC (alpha 10) on the Pendulum data of the alpha
//! sweep (SAC behaviour of 7,000 steps, here 200 episodes), then at 200 of the data's states:
//! the best of 10 policy draws by the reward critic's mean Q against the mean action, by their
//! critic values and by the truth, a 61-step discounted rollout from the state that takes the
//! action first and then follows the mean action (the Pendulum state recovered from the
//! observation). Also how large the chosen actions are (are they at the torque bounds?), and
//! whether the critic orders 10 draws of `pi` at a state as their rollouts do: Kendall's tau
//! between the two, averaged over the states (0: no better than chance); and the reward critic's
//! input gradient there (its norm, which the gradient penalty holds near `L sqrt(dim)`). Also the
//! rollouts of the best of 10 fresh draws ranked by the heads' mean minus 0, 1 and 2 of their
//! standard deviations: does a pessimistic ranking pick better actions?
//!
//! `cargo run --release --example best_of_n_check -- [STEPS] [PARAMS]` (default 10,000 and
//! `{}`); `PARAMS` is a JSON object of job parameters over the run's (for example
//! `{"lipschitz": 1e9}`, the gradient penalty off in effect). The run is at the authors'
//! `lipschitz: 30`, as the benchmarks are, unless `PARAMS` says otherwise.

use std::ops::ControlFlow;

use bopah::rl::continuous::mlp::MlpTape;
use bopah::rl::continuous::policy::ContinuousPolicy;
use bopah::rl::envs::pendulum::{Pendulum, PendulumVersion};
use bopah::training::continuous::{run_continuous_job, Checkpointing};
use bopah::vocabulary::Algorithm;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

/// The ranking's value of `a` (environment units) at observation `obs`: the mean of the reward
/// critic's heads.
fn critic_value(policy: &ContinuousPolicy, obs: &[f32], a: &[f32]) -> f64 {
    critic_lcb(policy, obs, a, 0.0)
}

/// The mean minus `kappa` standard deviations of the reward critic's heads at `(obs, a)`.
fn critic_lcb(policy: &ContinuousPolicy, obs: &[f32], a: &[f32], kappa: f64) -> f64 {
    let ranking = policy.ranking.as_ref().expect("KLAC ranks by its reward critic");
    let mut sa = policy.observations.apply(obs);
    sa.extend(a.iter().map(|x| x / policy.max_action));
    let mut tape = MlpTape::default();
    let heads: Vec<f64> = std::iter::once(&ranking.critic)
        .chain(&ranking.more_critics)
        .map(|h| f64::from(h.forward(&sa, 1, &mut tape)[0]))
        .collect();
    let n = heads.len() as f64;
    let mean = heads.iter().sum::<f64>() / n;
    let std = (heads.iter().map(|q| (q - mean).powi(2)).sum::<f64>() / n).sqrt();
    mean - kappa * std
}

/// Of 10 draws of `pi` at `obs`, the one with the largest `critic_lcb` at each of `kappas`.
fn best_by_lcb(policy: &ContinuousPolicy, obs: &[f32], kappas: &[f64], rng: &mut ChaCha8Rng) -> Vec<f32> {
    let draws: Vec<f32> = (0..10).map(|_| policy.act(obs, true, rng).action[0]).collect();
    kappas
        .iter()
        .map(|&k| {
            let value = |a: f32| critic_lcb(policy, obs, &[a], k);
            draws
                .iter()
                .copied()
                .fold(draws[0], |b, a| if value(a) > value(b) { a } else { b })
        })
        .collect()
}

/// Discounted return of `first`, then 60 mean actions, from `env`.
fn rollout(policy: &ContinuousPolicy, mut env: Pendulum, first: f32, rng: &mut ChaCha8Rng) -> f64 {
    let mut total = env.step(f64::from(first)).reward;
    let mut discount = 0.99;
    for _ in 0..60 {
        let o: Vec<f32> = env.observation().iter().map(|&x| x as f32).collect();
        let a = policy.mean_action(&o, rng)[0];
        total += discount * env.step(f64::from(a)).reward;
        discount *= 0.99;
    }
    total
}

/// The first reward head's input gradient at `[standardised obs, a / max_action]`: its norm (what
/// the gradient penalty thresholds at `L sqrt(dim)`) and its action part.
fn input_gradient(policy: &ContinuousPolicy, obs: &[f32], a: &[f32]) -> (f64, f64) {
    let ranking = policy.ranking.as_ref().expect("KLAC ranks by its reward critic");
    let mut sa = policy.observations.apply(obs);
    sa.extend(a.iter().map(|x| x / policy.max_action));
    let mut tape = MlpTape::default();
    ranking.critic.forward(&sa, 1, &mut tape);
    ranking.critic.input_gradient(&mut tape, &[1.0]);
    let g = &tape.input_grad;
    let norm = g.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    (norm, f64::from(g[g.len() - 1]))
}

/// Kendall's tau between the critic's values and the rollouts' of 10 draws of `pi` at `obs`.
fn draws_tau(policy: &ContinuousPolicy, obs: &[f32], env: Pendulum, rng: &mut ChaCha8Rng) -> f64 {
    let draws: Vec<Vec<f32>> = (0..10).map(|_| policy.act(obs, true, rng).action).collect();
    let critic: Vec<f64> = draws.iter().map(|a| critic_value(policy, obs, a)).collect();
    let truth: Vec<f64> = draws.iter().map(|a| rollout(policy, env, a[0], rng)).collect();
    let (mut concordant, mut pairs) = (0.0, 0.0);
    for i in 0..draws.len() {
        for j in i + 1..draws.len() {
            concordant += ((critic[i] - critic[j]) * (truth[i] - truth[j])).signum();
            pairs += 1.0;
        }
    }
    concordant / pairs
}

/// The LCB widths the best of 10 is also ranked by (0: the heads' mean, the authors' rule).
const LCB_KAPPAS: [f64; 3] = [0.0, 1.0, 2.0];

fn main() {
    let steps: u64 = std::env::args().nth(1).map_or(10_000, |s| s.parse().expect("STEPS"));
    let extra: serde_json::Map<String, serde_json::Value> =
        std::env::args().nth(2).map_or_else(Default::default, |s| {
            serde_json::from_str(&s).expect("PARAMS: a JSON object")
        });
    let data = bopah::rl::continuous::behaviour_data::behaviour_episodes(PendulumVersion::V1, 7000, 200, 0);
    let dataset = bopah::data::continuous::ContinuousDataset::from_collected(&data.episodes);
    let mut params = json!({"alpha": 10, "steps": steps, "environment": "pendulum-v1", "max_action": 2.0,
                        "eval_interval": steps, "eval_episodes": 10, "lipschitz": 30});
    params.as_object_mut().expect("an object").extend(extra.clone());
    let spec = bopah::data::continuous_params::continuous_job_spec(Algorithm::Klac, &params, 200).unwrap();
    let checkpoints = Checkpointing {
        resume: None,
        sink: None,
        ..Default::default()
    };
    let report = run_continuous_job(&dataset, &spec, 0, &mut |_| ControlFlow::Continue(()), checkpoints).unwrap();
    let last = report.evaluations.last().unwrap();
    let policy = &report.policy;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut sums = [0.0f64; 10];
    let mut lcb_sums = [0.0f64; LCB_KAPPAS.len()];
    let mut n = 0.0;
    for episode in data.episodes.iter().step_by(10) {
        for s in episode.iter().step_by(20) {
            let o = &s.state;
            let mean = policy.mean_action(o, &mut rng);
            let best = policy.best_of_n(o, &mut rng).unwrap();
            let env = Pendulum::at(
                PendulumVersion::V1,
                f64::from(o[1]).atan2(f64::from(o[0])),
                f64::from(o[2]),
            );
            let row = [
                f64::from(best[0].abs()),
                f64::from(mean[0].abs()),
                f64::from(u8::from(best[0].abs() > 1.9)),
                critic_value(policy, o, &best),
                critic_value(policy, o, &mean),
                rollout(policy, env, best[0], &mut rng),
                rollout(policy, env, mean[0], &mut rng),
                draws_tau(policy, o, env, &mut rng),
                input_gradient(policy, o, &mean).0,
                input_gradient(policy, o, &mean).1.abs(),
            ];
            // The same 10 draws ranked by the heads' mean and by LCBs one and two heads'
            // standard deviations down, each rolled out.
            let by_lcb = best_by_lcb(policy, o, &LCB_KAPPAS, &mut rng);
            for (t, a) in lcb_sums.iter_mut().zip(by_lcb) {
                *t += rollout(policy, env, a, &mut rng);
            }
            for (t, x) in sums.iter_mut().zip(row) {
                *t += x;
            }
            n += 1.0;
        }
    }
    let m: Vec<f64> = sums.iter().map(|t| t / n).collect();
    let out = json!({
        "steps": steps,
        "return_mean_action": last.mean_action_return, "return_best_of_10": last.best_of_n_return,
        "states": n, "abs_action_best": m[0], "abs_action_mean": m[1], "best_at_torque_bound": m[2],
        "critic_best": m[3], "critic_mean": m[4], "rollout_best": m[5], "rollout_mean": m[6],
        "kendall_tau_critic_vs_rollout": m[7], "input_gradient_norm": m[8],
        "abs_action_gradient": m[9], "params": extra,
        "rollout_best_by_lcb": LCB_KAPPAS.iter().zip(lcb_sums).map(|(k, t)| json!({"kappa": k, "rollout": t / n}))
            .collect::<Vec<_>>(),
    });
    println!("{out}");
}
