//! Whether a Q critic's values stay inside the returns its data allow: a read-only reading of
//! trained networks.
//!
//! A reward critic (the `Q_R` of §6.2's KLAC and AC-BOPAH, BCQ's and BEAR-QL's Q heads) is
//! regressed to `r + gamma (1 - d) Q'(s', a')`. Every reward of the data lies in
//! `[r_min, r_max]`, so every discounted return, and the true Q of any policy on these dynamics,
//! lies in `[min(r_min, 0) / (1 - gamma), max(r_max, 0) / (1 - gamma)]` (the zeros for
//! episodes that end). A critic whose values at the data's own state-action pairs leave that
//! range estimates returns no policy can have: its targets fed on their own extrapolation.
//! Measured on Pendulum (docs/results.md, "BEAR's critic diverges"): BEAR-QL's Q heads at
//! +9,058 on average at 156,056 steps, against a bound of 0, after its return fell below the
//! behaviour's.

use super::mlp::{Mlp, MlpTape};

/// The range of discounted returns that rewards in `[low, high]` allow.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReturnBounds {
    pub low: f64,
    pub high: f64,
}

impl ReturnBounds {
    /// The bounds of the returns of `rewards` discounted by `gamma < 1`; `None` without
    /// rewards, with a non-finite one, or with `gamma` outside `[0, 1)`.
    pub fn of_rewards(rewards: &[f32], gamma: f64) -> Option<ReturnBounds> {
        if rewards.is_empty() || !(0.0..1.0).contains(&gamma) || rewards.iter().any(|r| !r.is_finite()) {
            return None;
        }
        let (lo, hi) = rewards.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
            (lo.min(f64::from(r)), hi.max(f64::from(r)))
        });
        Some(ReturnBounds {
            low: lo.min(0.0) / (1.0 - gamma),
            high: hi.max(0.0) / (1.0 - gamma),
        })
    }
}

/// A critic's values at some state-action rows of its data, against [`ReturnBounds`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct CriticValues {
    /// Mean over the (row, Q head) pairs.
    pub mean: f64,
    /// Fraction of the pairs above `high_bound`.
    pub above_bound: f64,
    /// Fraction of the pairs below `low_bound`.
    pub below_bound: f64,
    /// `max(r_max, 0) / (1 - gamma)` over the rewards the critic trains on.
    pub high_bound: f64,
    /// `min(r_min, 0) / (1 - gamma)`.
    pub low_bound: f64,
}

impl CriticValues {
    /// Fraction of the pairs outside the bounds.
    pub fn out_of_bounds(&self) -> f64 {
        self.above_bound + self.below_bound
    }
}

/// [`CriticValues`] of the Q heads `heads` at `rows` rows `[s, a]` of `sa`; `None` without rows
/// or heads.
pub fn critic_values(heads: &[Mlp], sa: &[f32], rows: usize, bounds: ReturnBounds) -> Option<CriticValues> {
    if rows == 0 || heads.is_empty() {
        return None;
    }
    let mut tape = MlpTape::default();
    let (mut total, mut above, mut below) = (0.0f64, 0usize, 0usize);
    for head in heads {
        for &q in head.forward(sa, rows, &mut tape).iter() {
            let q = f64::from(q);
            total += q;
            above += usize::from(q > bounds.high);
            below += usize::from(q < bounds.low);
        }
    }
    let n = (rows * heads.len()) as f64;
    Some(CriticValues {
        mean: total / n,
        above_bound: above as f64 / n,
        below_bound: below as f64 / n,
        high_bound: bounds.high,
        low_bound: bounds.low,
    })
}

/// `n` rows of `[s, a]` spread evenly over a data set of `len` rows (every row where `n >= len`):
/// the indices `floor(i len / n)`.
pub fn spread_rows(len: usize, n: usize) -> Vec<usize> {
    let n = n.min(len);
    (0..n).map(|i| i * len / n).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_bounds_are_the_extreme_rewards_over_one_minus_gamma_with_zero_for_an_ending() {
        let b = ReturnBounds::of_rewards(&[-16.0, -3.0, -0.5], 0.99).unwrap();
        assert!((b.low + 1600.0).abs() < 1e-9 && b.high == 0.0, "{b:?}");
        let b = ReturnBounds::of_rewards(&[1.0, 4.0], 0.9).unwrap();
        assert!(b.low == 0.0 && (b.high - 40.0).abs() < 1e-9, "{b:?}");
        assert!(ReturnBounds::of_rewards(&[], 0.9).is_none());
        assert!(ReturnBounds::of_rewards(&[1.0, f32::NAN], 0.9).is_none());
        assert!(ReturnBounds::of_rewards(&[1.0], 1.0).is_none());
    }

    #[test]
    fn the_reading_counts_the_heads_values_outside_the_bounds_against_a_direct_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let heads: Vec<Mlp> = (0..2).map(|_| Mlp::new(&[3, 8, 1], &mut rng)).collect();
        let rows = 50;
        let sa: Vec<f32> = (0..rows * 3).map(|i| ((i * 37 % 101) as f32 / 10.0) - 5.0).collect();
        // The values themselves, by a forward pass of each head on its own.
        let values: Vec<f64> = heads
            .iter()
            .flat_map(|h| {
                let mut tape = MlpTape::default();
                h.forward(&sa, rows, &mut tape)
                    .iter()
                    .map(|&q| f64::from(q))
                    .collect::<Vec<_>>()
            })
            .collect();
        let mut sorted = values.clone();
        sorted.sort_by(f64::total_cmp);
        // Bounds at the 20th and 70th percentiles: 20% below, 30% above.
        let bounds = ReturnBounds {
            low: (sorted[19] + sorted[20]) / 2.0,
            high: (sorted[69] + sorted[70]) / 2.0,
        };
        let r = critic_values(&heads, &sa, rows, bounds).unwrap();
        assert!(
            (r.below_bound - 0.2).abs() < 1e-12 && (r.above_bound - 0.3).abs() < 1e-12,
            "{r:?}"
        );
        assert!((r.out_of_bounds() - 0.5).abs() < 1e-12);
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        assert!((r.mean - mean).abs() < 1e-9 * mean.abs().max(1.0));
        assert_eq!((r.low_bound, r.high_bound), (bounds.low, bounds.high));
        assert!(critic_values(&heads, &sa, 0, bounds).is_none());
        assert!(critic_values(&[], &sa, rows, bounds).is_none());
    }

    #[test]
    fn spread_rows_cover_the_data_evenly() {
        assert_eq!(spread_rows(10, 5), vec![0, 2, 4, 6, 8]);
        assert_eq!(spread_rows(3, 5), vec![0, 1, 2]);
        assert!(spread_rows(0, 5).is_empty());
    }
}
