//! The finite MDP `M = <S, A, P, R, d0, gamma>` of the paper's §3, with sparse transition rows.
//!
//! Row `s * A + a` lists the successors `s'` of `(s, a)` with their probabilities; an empty row is
//! a terminal pair (value 0 from there on), as in the SPIBB protocol's MLE model. Policies are
//! flat `S * A` row-major probability tables.

use std::sync::{Arc, OnceLock};

use crate::rl::sparse_lu::{SparseLu, SymbolicLu};

/// How `I - gamma P_pi` of one MDP maps onto its sparse LU storage.
#[derive(Debug)]
pub struct DirectLayout {
    pub symbolic: Arc<SymbolicLu>,
    /// Storage position of each transition entry (parallel to [`FiniteMdp::next`]).
    pub entry_pos: Vec<u32>,
    /// Storage position of each diagonal entry.
    pub diag_pos: Vec<u32>,
}

/// A finite MDP with sparse transitions and a known reward `R(s, a)`.
#[derive(Debug, Clone)]
pub struct FiniteMdp {
    /// Ordering, fill pattern and scatter positions of `I - gamma P_pi`, computed on first use
    /// (see [`crate::rl::sparse_lu`]); they depend only on the transition pattern.
    pub symbolic: OnceLock<Arc<DirectLayout>>,
    pub states: usize,
    pub actions: usize,
    pub gamma: f64,
    pub initial_state: usize,
    /// `R(s, a)`, row-major `S * A`.
    pub reward: Vec<f64>,
    /// Offsets into `next`/`prob` for each `(s, a)` row: `S * A + 1` entries.
    pub row_ptr: Vec<usize>,
    pub next: Vec<usize>,
    pub prob: Vec<f64>,
}

impl FiniteMdp {
    /// Build from a dense `T[s][a][s']` table (zeros are dropped).
    pub fn from_dense(gamma: f64, initial_state: usize, transitions: &[Vec<Vec<f64>>], reward: Vec<f64>) -> Self {
        let states = transitions.len();
        let actions = transitions.first().map_or(0, |r| r.len());
        let mut row_ptr = vec![0];
        let (mut next, mut prob) = (Vec::new(), Vec::new());
        for row in transitions {
            for probs in row {
                for (s2, &p) in probs.iter().enumerate() {
                    if p != 0.0 {
                        next.push(s2);
                        prob.push(p);
                    }
                }
                row_ptr.push(next.len());
            }
        }
        FiniteMdp::new(states, actions, gamma, initial_state, reward, row_ptr, next, prob)
    }

    /// Assemble from sparse rows (`row_ptr` has `S * A + 1` offsets into `next`/`prob`).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        states: usize,
        actions: usize,
        gamma: f64,
        initial_state: usize,
        reward: Vec<f64>,
        row_ptr: Vec<usize>,
        next: Vec<usize>,
        prob: Vec<f64>,
    ) -> Self {
        FiniteMdp {
            symbolic: OnceLock::new(),
            states,
            actions,
            gamma,
            initial_state,
            reward,
            row_ptr,
            next,
            prob,
        }
    }

    /// The symbolic LU of `I - gamma P_pi` for any policy (pattern: union over actions), with
    /// the storage position of every transition entry and diagonal.
    pub fn direct_layout(&self) -> Arc<DirectLayout> {
        self.symbolic
            .get_or_init(|| {
                let pattern: Vec<Vec<usize>> = (0..self.states)
                    .map(|s| {
                        let mut cols: Vec<usize> = (0..self.actions)
                            .flat_map(|a| self.row(s, a).0.iter().copied())
                            .collect();
                        cols.sort_unstable();
                        cols.dedup();
                        cols
                    })
                    .collect();
                let symbolic = Arc::new(SymbolicLu::analyse(self.states, &pattern));
                let mut entry_pos = vec![0u32; self.next.len()];
                for s in 0..self.states {
                    for k in self.row_ptr[s * self.actions]..self.row_ptr[(s + 1) * self.actions] {
                        entry_pos[k] = SparseLu::position(&symbolic, s, self.next[k]) as u32;
                    }
                }
                let diag_pos = (0..self.states)
                    .map(|s| SparseLu::position(&symbolic, s, s) as u32)
                    .collect();
                Arc::new(DirectLayout {
                    symbolic,
                    entry_pos,
                    diag_pos,
                })
            })
            .clone()
    }

    /// The successors of `(s, a)` and their probabilities.
    #[inline]
    pub fn row(&self, s: usize, a: usize) -> (&[usize], &[f64]) {
        let r = s * self.actions + a;
        let (lo, hi) = (self.row_ptr[r], self.row_ptr[r + 1]);
        (&self.next[lo..hi], &self.prob[lo..hi])
    }

    /// `sum_s' P(s'|s,a) v(s')`.
    #[inline]
    pub fn expected_next(&self, s: usize, a: usize, v: &[f64]) -> f64 {
        let (next, prob) = self.row(s, a);
        next.iter().zip(prob).map(|(&s2, p)| p * v[s2]).sum()
    }

    /// `Q(s, a) = reward(s, a) + gamma sum_s' P(s'|s,a) V(s')` for every pair.
    pub fn backup(&self, reward: &[f64], v: &[f64]) -> Vec<f64> {
        let mut q = vec![0.0; self.states * self.actions];
        for s in 0..self.states {
            for a in 0..self.actions {
                let k = s * self.actions + a;
                q[k] = reward[k] + self.gamma * self.expected_next(s, a, v);
            }
        }
        q
    }

    /// `out(s') = sum_{s,a} weight(s, a) P(s'|s,a)`: the transpose product of the adjoint method.
    pub fn pull_back(&self, weight: &[f64], out: &mut [f64]) {
        out.iter_mut().for_each(|x| *x = 0.0);
        for s in 0..self.states {
            for a in 0..self.actions {
                let w = weight[s * self.actions + a];
                if w == 0.0 {
                    continue;
                }
                let (next, prob) = self.row(s, a);
                for (&s2, p) in next.iter().zip(prob) {
                    out[s2] += w * p;
                }
            }
        }
    }

    /// The same MDP with another reward table.
    pub fn with_reward(&self, reward: Vec<f64>) -> FiniteMdp {
        FiniteMdp { reward, ..self.clone() }
    }
}

/// The uniform policy.
pub fn uniform_policy(states: usize, actions: usize) -> Vec<f64> {
    vec![1.0 / actions as f64; states * actions]
}

/// Max-norm distance between two tables.
pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}
