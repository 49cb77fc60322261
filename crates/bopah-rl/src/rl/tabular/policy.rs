//! A trained tabular policy `pi(a|s)` and the three ways the service answers an action query:
//! sample an action, take the most probable one, or return the whole distribution. Every
//! answer carries `log pi(a|s)` of the returned action, so callers can log propensities for the
//! next dataset.

use rand::Rng;

/// How an action query is answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActMode {
    /// Draw `a ~ pi(.|s)`.
    Sample,
    /// `argmax_a pi(a|s)` (lowest index on ties).
    Greedy,
    /// The most probable action plus the whole row `pi(.|s)`.
    Distribution,
}

/// `pi(a|s)`, row-major S x A, each row a distribution.
#[derive(Debug, Clone, PartialEq)]
pub struct TabularPolicy {
    pub states: usize,
    pub actions: usize,
    pub probabilities: Vec<f64>,
    /// `ln pi(a|s)`, computed once.
    pub log_probabilities: Vec<f64>,
}

/// One answered query.
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    pub action: usize,
    pub log_prob: f64,
}

impl TabularPolicy {
    /// A policy from its S x A table; `None` if the shape is wrong.
    pub fn new(states: usize, actions: usize, probabilities: Vec<f64>) -> Option<Self> {
        (actions > 0 && probabilities.len() == states * actions).then(|| TabularPolicy {
            states,
            actions,
            log_probabilities: probabilities.iter().map(|p| p.ln()).collect(),
            probabilities,
        })
    }

    /// `pi(.|s)`.
    pub fn row(&self, state: usize) -> &[f64] {
        &self.probabilities[state * self.actions..(state + 1) * self.actions]
    }

    /// Answer one query for `state` (which must be `< states`).
    pub fn act(&self, state: usize, mode: ActMode, rng: &mut impl Rng) -> Action {
        let row = self.row(state);
        let action = match mode {
            ActMode::Greedy | ActMode::Distribution => {
                let mut best = 0;
                for (a, p) in row.iter().enumerate() {
                    if *p > row[best] {
                        best = a;
                    }
                }
                best
            }
            ActMode::Sample => {
                let total: f64 = row.iter().sum();
                let u = rng.gen::<f64>() * total;
                let mut acc = 0.0;
                let mut chosen = None;
                for (a, p) in row.iter().enumerate() {
                    acc += p;
                    if u < acc && *p > 0.0 {
                        chosen = Some(a);
                        break;
                    }
                }
                // Rounding can leave u at the very top: take the last action with mass.
                chosen.unwrap_or_else(|| row.iter().rposition(|p| *p > 0.0).unwrap_or(0))
            }
        };
        Action {
            action,
            log_prob: self.log_probabilities[state * self.actions + action],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn sampled_frequencies_match_the_row_and_greedy_takes_the_mode() {
        let pi = TabularPolicy::new(2, 3, vec![0.2, 0.5, 0.3, 0.0, 0.0, 1.0]).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 200_000;
        let mut counts = [0usize; 3];
        for _ in 0..n {
            counts[pi.act(0, ActMode::Sample, &mut rng).action] += 1;
        }
        for a in 0..3 {
            let f = counts[a] as f64 / n as f64;
            // Four standard errors of a binomial frequency.
            let se = (pi.row(0)[a] * (1.0 - pi.row(0)[a]) / n as f64).sqrt();
            assert!((f - pi.row(0)[a]).abs() < 4.0 * se, "action {a}: {f}");
        }
        assert_eq!(pi.act(0, ActMode::Greedy, &mut rng).action, 1);
        let a = pi.act(1, ActMode::Sample, &mut rng);
        assert_eq!((a.action, a.log_prob), (2, 0.0));
        assert!((pi.act(0, ActMode::Distribution, &mut rng).log_prob - 0.5f64.ln()).abs() < 1e-15);
    }

    #[test]
    fn a_table_of_the_wrong_shape_is_refused() {
        assert!(TabularPolicy::new(2, 3, vec![1.0; 5]).is_none());
    }
}
