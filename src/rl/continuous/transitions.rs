//! Logged or collected transitions as flat `f32` arrays, the form every continuous learner
//! reads: SAC's replay buffer, the offline datasets KLAC trains on, and the minibatches drawn
//! from either.

use rand::Rng;

/// `n` transitions, row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Transitions {
    pub observation_dim: usize,
    pub action_dim: usize,
    pub observations: Vec<f32>,
    /// In (-1, 1).
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_observations: Vec<f32>,
    /// 1 for a true terminal (never for a time-limit truncation).
    pub terminals: Vec<f32>,
}

impl Transitions {
    pub fn new(observation_dim: usize, action_dim: usize) -> Self {
        Transitions {
            observation_dim,
            action_dim,
            ..Default::default()
        }
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    pub fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next: &[f32], terminal: bool) {
        self.observations.extend_from_slice(obs);
        self.actions.extend_from_slice(action);
        self.rewards.push(reward);
        self.next_observations.extend_from_slice(next);
        self.terminals.push(if terminal { 1.0 } else { 0.0 });
    }

    /// Replace `batch`'s contents by `size` rows drawn uniformly with replacement.
    pub fn sample_into(&self, size: usize, rng: &mut impl Rng, batch: &mut Transitions) {
        let (od, ad) = (self.observation_dim, self.action_dim);
        batch.observation_dim = od;
        batch.action_dim = ad;
        for v in [
            &mut batch.observations,
            &mut batch.actions,
            &mut batch.rewards,
            &mut batch.next_observations,
            &mut batch.terminals,
        ] {
            v.clear();
        }
        for _ in 0..size {
            let i = rng.gen_range(0..self.len());
            batch
                .observations
                .extend_from_slice(&self.observations[i * od..(i + 1) * od]);
            batch
                .next_observations
                .extend_from_slice(&self.next_observations[i * od..(i + 1) * od]);
            batch.actions.extend_from_slice(&self.actions[i * ad..(i + 1) * ad]);
            batch.rewards.push(self.rewards[i]);
            batch.terminals.push(self.terminals[i]);
        }
    }
}
