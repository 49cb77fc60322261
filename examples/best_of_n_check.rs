//! Does the reward critic rank actions? KLAC (alpha 10) on the Pendulum data of the alpha
//! sweep (SAC behaviour of 7,000 steps, here 200 episodes), then at 200 of the data's states:
//! the best of 10 policy draws by the reward critic's mean Q against the mean action, by their
//! critic values and by the truth, a 61-step discounted rollout from the state that takes the
//! action first and then follows the mean action (the Pendulum state recovered from the
//! observation). Also how large the chosen actions are (are they at the torque bounds?).
//!
//! `cargo run --release --example best_of_n_check -- [STEPS]` (default 10,000).

use std::ops::ControlFlow;

use bopah::rl::continuous::mlp::MlpTape;
use bopah::rl::continuous::policy::ContinuousPolicy;
use bopah::rl::envs::pendulum::{Pendulum, PendulumVersion};
use bopah::training::continuous::{run_continuous_job, Checkpointing};
use bopah::vocabulary::Algorithm;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

/// The ranking's value of `a` (environment units) at observation `obs`.
fn critic_value(policy: &ContinuousPolicy, obs: &[f32], a: &[f32]) -> f64 {
    let ranking = policy.ranking.as_ref().expect("KLAC ranks by its reward critic");
    let mut sa = policy.observations.apply(obs);
    sa.extend(a.iter().map(|x| x / policy.max_action));
    let mut tape = MlpTape::default();
    let heads = std::iter::once(&ranking.critic).chain(&ranking.more_critics);
    let total: f32 = heads.map(|h| h.forward(&sa, 1, &mut tape)[0]).sum();
    f64::from(total) / (1 + ranking.more_critics.len()) as f64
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

fn main() {
    let steps: u64 = std::env::args().nth(1).map_or(10_000, |s| s.parse().expect("STEPS"));
    let data = bopah::rl::continuous::behaviour_data::behaviour_episodes(PendulumVersion::V1, 7000, 200, 0);
    let dataset = bopah::data::continuous::ContinuousDataset::from_collected(&data.episodes);
    let params = json!({"alpha": 10, "steps": steps, "environment": "pendulum-v1", "max_action": 2.0,
                        "eval_interval": steps, "eval_episodes": 10});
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
    let mut sums = [0.0f64; 7];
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
            ];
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
    });
    println!("{out}");
}
