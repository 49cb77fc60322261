//! The KLAC trainer: reproducible by seed, and its critics learn a reward that depends on the
//! state.

use bopah::rl::continuous::ac_bopah::{AcBopah, AcBopahConfig, Transitions};
use bopah::rl::continuous::standard_normal;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn synthetic(n: usize, rng: &mut ChaCha8Rng) -> Transitions {
    let mut d = Transitions {
        observation_dim: 2,
        action_dim: 1,
        ..Default::default()
    };
    for _ in 0..n {
        let s = [standard_normal(rng), standard_normal(rng)];
        let a = (0.5 * standard_normal(rng)).tanh();
        d.observations.extend(s);
        d.actions.push(a);
        d.rewards.push(s[0] - 0.5 * a * a);
        d.next_observations.extend([s[0] * 0.9, s[1] * 0.9]);
        d.terminals.push(1.0);
    }
    d
}

fn small() -> AcBopahConfig {
    AcBopahConfig {
        hidden: 16,
        heads: 3,
        batch: 32,
        learning_rate: 3e-3,
        ..AcBopahConfig::default()
    }
}

#[test]
fn the_same_seed_trains_the_same_networks() {
    let run = || {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let data = synthetic(256, &mut rng);
        let mut agent = AcBopah::klac(2, 1, 1.0, small(), &mut rng);
        for _ in 0..20 {
            agent.step(&data, &Transitions::default(), &[], &mut rng);
        }
        (agent.actor.params.clone(), agent.reward.q.heads[0].params.clone())
    };
    assert_eq!(run(), run());
}

#[test]
fn the_reward_critic_learns_a_one_step_reward() {
    // Every transition is terminal, so Q_r(s, a) should approach r = s_0 - a^2 / 2.
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let data = synthetic(512, &mut rng);
    let mut agent = AcBopah::klac(2, 1, 1.0, small(), &mut rng);
    let first = agent.step(&data, &Transitions::default(), &[], &mut rng).0.reward_q;
    let mut last = first;
    for _ in 0..1500 {
        last = agent.step(&data, &Transitions::default(), &[], &mut rng).0.reward_q;
    }
    assert!(last < 0.1 * first, "reward critic loss {first} -> {last}");
    let q = agent.reward.q.predict(&[1.0, 0.0, 0.0, -1.0, 0.0, 0.0], 2);
    let (hi, lo): (f32, f32) = (q[..3].iter().sum::<f32>() / 3.0, q[3..].iter().sum::<f32>() / 3.0);
    assert!(
        (hi - 1.0).abs() < 0.3 && (lo + 1.0).abs() < 0.3,
        "Q(s0 = 1) = {hi}, Q(s0 = -1) = {lo}"
    );
}
