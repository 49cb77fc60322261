//! The maximum-likelihood model `M_hat` of §3 from logged trajectories: `P_hat = N(s,a,s') /
//! N(s,a)`, with unseen pairs sent to an absorbing state (BOPAH protocol) or given an empty,
//! terminal row (SPIBB protocol); and the count-based behaviour-policy estimate.

use super::mdp::FiniteMdp;

/// One logged step `(s, a, r, s')`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub state: usize,
    pub action: usize,
    pub reward: f64,
    pub next_state: usize,
}

/// One episode of logged steps.
pub type Trajectory = Vec<Transition>;

/// What the MLE model does with a pair that never occurs in the data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnseenPairs {
    /// Go to this absorbing state with probability one.
    Absorbing(usize),
    /// An empty row: the episode ends there, value 0.
    Terminal,
}

/// Sparse visit counts `N(s, a, s')` and `N(s, a)`.
#[derive(Debug, Clone)]
pub struct TransitionCounts {
    pub states: usize,
    pub actions: usize,
    pub row_ptr: Vec<usize>,
    pub next: Vec<usize>,
    pub count: Vec<f64>,
    /// `N(s, a)`, row-major.
    pub pair_count: Vec<f64>,
    /// Sum of logged rewards per pair (for the empirical reward model).
    pub reward_sum: Vec<f64>,
}

impl TransitionCounts {
    /// Count the transitions of the given trajectories.
    pub fn from_trajectories<'a>(
        states: usize,
        actions: usize,
        trajectories: impl IntoIterator<Item = &'a Trajectory>,
    ) -> Self {
        let mut triples: Vec<(usize, usize)> = Vec::new();
        let mut pair_count = vec![0.0; states * actions];
        let mut reward_sum = vec![0.0; states * actions];
        for t in trajectories {
            for step in t {
                let k = step.state * actions + step.action;
                triples.push((k, step.next_state));
                pair_count[k] += 1.0;
                reward_sum[k] += step.reward;
            }
        }
        triples.sort_unstable();
        let mut row_ptr = vec![0usize; states * actions + 1];
        let (mut next, mut count) = (Vec::new(), Vec::new());
        let mut i = 0;
        for k in 0..states * actions {
            while i < triples.len() && triples[i].0 == k {
                let s2 = triples[i].1;
                let mut c = 0.0;
                while i < triples.len() && triples[i] == (k, s2) {
                    c += 1.0;
                    i += 1;
                }
                next.push(s2);
                count.push(c);
            }
            row_ptr[k + 1] = next.len();
        }
        TransitionCounts {
            states,
            actions,
            row_ptr,
            next,
            count,
            pair_count,
            reward_sum,
        }
    }

    /// Mean logged reward per pair, 0 where unseen.
    pub fn mean_reward(&self) -> Vec<f64> {
        self.reward_sum
            .iter()
            .zip(&self.pair_count)
            .map(|(r, n)| if *n > 0.0 { r / n } else { 0.0 })
            .collect()
    }

    /// The MLE MDP with the given reward table.
    pub fn mle_mdp(&self, gamma: f64, initial_state: usize, reward: Vec<f64>, unseen: UnseenPairs) -> FiniteMdp {
        let mut row_ptr = vec![0usize];
        let (mut next, mut prob) = (Vec::with_capacity(self.next.len()), Vec::with_capacity(self.next.len()));
        for k in 0..self.states * self.actions {
            let (lo, hi) = (self.row_ptr[k], self.row_ptr[k + 1]);
            if hi > lo {
                let n = self.pair_count[k];
                for j in lo..hi {
                    next.push(self.next[j]);
                    prob.push(self.count[j] / n);
                }
            } else if let UnseenPairs::Absorbing(z) = unseen {
                next.push(z);
                prob.push(1.0);
            }
            row_ptr.push(next.len());
        }
        FiniteMdp::new(
            self.states,
            self.actions,
            gamma,
            initial_state,
            reward,
            row_ptr,
            next,
            prob,
        )
    }

    /// The behaviour policy estimated from counts, `mu(a|s) ∝ N(s, a) + prior` (uniform where a
    /// state was never visited).
    pub fn behaviour_policy(&self, prior: f64) -> Vec<f64> {
        let mut mu = vec![0.0; self.states * self.actions];
        for s in 0..self.states {
            let row = &self.pair_count[s * self.actions..(s + 1) * self.actions];
            let total: f64 = row.iter().map(|c| c + prior).sum();
            for a in 0..self.actions {
                mu[s * self.actions + a] = if total > 0.0 {
                    (row[a] + prior) / total
                } else {
                    1.0 / self.actions as f64
                };
            }
        }
        mu
    }
}

/// Split trajectories into `k` contiguous folds the way the reference does
/// (`[floor(N j / k), floor(N (j + 1) / k))`), returning fold boundaries.
pub fn fold_bounds(n: usize, k: usize) -> Vec<(usize, usize)> {
    (0..k).map(|j| (n * j / k, n * (j + 1) / k)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(state: usize, action: usize, reward: f64, next_state: usize) -> Transition {
        Transition {
            state,
            action,
            reward,
            next_state,
        }
    }

    #[test]
    fn counts_give_the_mle_model_the_mean_reward_and_the_behaviour_estimate() {
        let trajs = vec![
            vec![step(0, 1, 1.0, 1), step(1, 0, 0.0, 2)],
            vec![step(0, 1, 3.0, 2), step(0, 0, 0.5, 1)],
        ];
        let c = TransitionCounts::from_trajectories(3, 2, &trajs);
        assert_eq!(c.pair_count, vec![1.0, 2.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(c.mean_reward(), vec![0.5, 2.0, 0.0, 0.0, 0.0, 0.0]);
        let m = c.mle_mdp(0.9, 0, c.mean_reward(), UnseenPairs::Absorbing(2));
        assert_eq!(m.row(0, 1), (&[1usize, 2][..], &[0.5, 0.5][..]));
        assert_eq!(
            m.row(2, 0),
            (&[2usize][..], &[1.0][..]),
            "unseen pairs go to the absorbing state"
        );
        let t = c.mle_mdp(0.9, 0, c.mean_reward(), UnseenPairs::Terminal);
        assert!(t.row(1, 1).0.is_empty(), "or get an empty row");
        let mu = c.behaviour_policy(0.5);
        assert_eq!(&mu[0..2], &[1.5 / 4.0, 2.5 / 4.0]);
        assert_eq!(
            &mu[4..6],
            &[0.5, 0.5],
            "an unvisited state gets the prior, here uniform"
        );
        assert_eq!(fold_bounds(5, 2), vec![(0, 2), (2, 5)]);
    }
}
