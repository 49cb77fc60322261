//! Logged or collected transitions as flat `f32` arrays, the form every continuous learner
//! reads: SAC's replay buffer, the offline datasets KLAC trains on, and the minibatches drawn
//! from either. An offline dataset may carry bootstrap weights for a critic ensemble, drawn
//! once for the whole dataset as the authors' code does (one multinomial(N, 1/N) count per
//! sample and head); a minibatch then carries the rows' weights with it.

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
    /// Bootstrap weights `bootstrap[i * heads + k]` of row `i` for head `k`, or empty.
    pub bootstrap: Vec<f32>,
    /// Heads the bootstrap weights are for (0 when there are none).
    pub bootstrap_heads: usize,
}

impl Transitions {
    /// The bootstrap weights of this minibatch for `heads` heads: its own (drawn once per
    /// dataset), or a fresh multinomial resample of the minibatch when it has none.
    pub fn bootstrap_weights(&self, heads: usize, rng: &mut impl Rng) -> Vec<f32> {
        if self.bootstrap_heads == 0 {
            return super::ensemble::bootstrap_weights(self.len(), heads, rng);
        }
        assert_eq!(
            self.bootstrap_heads, heads,
            "bootstrap weights for another ensemble size"
        );
        self.bootstrap.clone()
    }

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

    /// Draw the dataset's bootstrap weights for `heads` heads: for each head, `N` draws with
    /// replacement from the `N` rows, counted per row.
    pub fn with_bootstrap(mut self, heads: usize, rng: &mut impl Rng) -> Self {
        let n = self.len();
        self.bootstrap = vec![0.0; n * heads];
        self.bootstrap_heads = heads;
        for k in 0..heads {
            for _ in 0..n {
                self.bootstrap[rng.gen_range(0..n) * heads + k] += 1.0;
            }
        }
        self
    }

    /// The `[s, a]` rows (observation then action, row-major) of the transitions at `rows`: the
    /// input of a critic at those state-action pairs.
    pub fn state_action_rows(&self, rows: &[usize]) -> Vec<f32> {
        let (od, ad) = (self.observation_dim, self.action_dim);
        let mut sa = Vec::with_capacity(rows.len() * (od + ad));
        for &i in rows {
            sa.extend_from_slice(&self.observations[i * od..(i + 1) * od]);
            sa.extend_from_slice(&self.actions[i * ad..(i + 1) * ad]);
        }
        sa
    }

    /// Replace `batch`'s contents by `size` rows drawn uniformly with replacement (with their
    /// bootstrap weights, if the dataset has them).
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
            &mut batch.bootstrap,
        ] {
            v.clear();
        }
        let heads = self.bootstrap_heads;
        batch.bootstrap_heads = heads;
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
            if heads > 0 {
                batch
                    .bootstrap
                    .extend_from_slice(&self.bootstrap[i * heads..(i + 1) * heads]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_action_rows_put_each_picked_rows_observation_before_its_action() {
        let mut t = Transitions::new(2, 1);
        for i in 0..4 {
            let x = i as f32;
            t.push(&[10.0 * x, 10.0 * x + 1.0], &[-x], x, &[0.0, 0.0], false);
        }
        assert_eq!(
            t.state_action_rows(&[3, 0, 3]),
            vec![30.0, 31.0, -3.0, 0.0, 1.0, -0.0, 30.0, 31.0, -3.0]
        );
        assert!(t.state_action_rows(&[]).is_empty());
    }
}
