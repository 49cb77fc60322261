//! Summary statistics of an uploaded dataset, as `GET /v1/datasets/{id}` reports them: episode
//! lengths, the distribution of (undiscounted) episode returns, how episodes end, and visit
//! counts per state and per action.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::dataset::TabularDataset;
use super::episodes::{Episode, EpisodeStep};

/// Five-number-and-mean summary of a sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Distribution {
    pub min: f64,
    pub p25: f64,
    pub median: f64,
    pub p75: f64,
    pub max: f64,
    pub mean: f64,
    pub std: f64,
}

impl Distribution {
    /// Of a non-empty sample (linear interpolation between order statistics; population std).
    pub fn of(values: &[f64]) -> Distribution {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let x = p * (v.len() - 1) as f64;
            let (lo, hi) = (x.floor() as usize, x.ceil() as usize);
            v[lo] + (v[hi] - v[lo]) * (x - lo as f64)
        };
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        Distribution {
            min: v[0],
            p25: q(0.25),
            median: q(0.5),
            p75: q(0.75),
            max: v[v.len() - 1],
            mean,
            std: var.sqrt(),
        }
    }
}

/// How long episodes are, what they return (undiscounted) and how they end: the part of a
/// summary both dataset kinds share.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EpisodeStats {
    pub episode_lengths: Distribution,
    /// Sum of rewards per episode.
    pub returns: Distribution,
    /// Episodes whose last row is terminal / a timeout / neither (cut off by the log).
    pub terminal_episodes: usize,
    pub timeout_episodes: usize,
    pub open_episodes: usize,
}

impl EpisodeStats {
    pub fn of<T: EpisodeStep>(episodes: &[Episode<T>]) -> EpisodeStats {
        let lengths: Vec<f64> = episodes.iter().map(|e| e.steps.len() as f64).collect();
        let returns: Vec<f64> = episodes.iter().map(|e| e.steps.iter().map(T::reward).sum()).collect();
        let ending = |f: &dyn Fn(&T) -> bool| episodes.iter().filter(|e| e.steps.last().is_some_and(f)).count();
        let terminal_episodes = ending(&|s| s.terminal());
        let timeout_episodes = ending(&|s| s.timeout() && !s.terminal());
        EpisodeStats {
            episode_lengths: Distribution::of(&lengths),
            returns: Distribution::of(&returns),
            terminal_episodes,
            timeout_episodes,
            open_episodes: episodes.len() - terminal_episodes - timeout_episodes,
        }
    }
}

/// What the dataset looks like.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DatasetSummary {
    #[serde(flatten)]
    pub episodes: EpisodeStats,
    /// Times each state appears as `state`.
    pub state_visits: Vec<u64>,
    /// Times each action was taken.
    pub action_visits: Vec<u64>,
    /// States never appearing as `state`.
    pub unvisited_states: usize,
    /// Distinct (state, action) pairs in the data.
    pub distinct_pairs: usize,
    /// Rows that carry a logged `behaviour_prob`.
    pub rows_with_behaviour_prob: usize,
}

impl DatasetSummary {
    pub fn of(d: &TabularDataset) -> DatasetSummary {
        let mut state_visits = vec![0u64; d.states];
        let mut action_visits = vec![0u64; d.actions];
        let mut pairs = vec![false; d.states * d.actions];
        let mut with_prob = 0;
        for s in d.episodes.iter().flat_map(|e| &e.steps) {
            state_visits[s.state] += 1;
            action_visits[s.action] += 1;
            pairs[s.state * d.actions + s.action] = true;
            with_prob += usize::from(s.behaviour_prob.is_some());
        }
        DatasetSummary {
            episodes: EpisodeStats::of(&d.episodes),
            unvisited_states: state_visits.iter().filter(|c| **c == 0).count(),
            state_visits,
            action_visits,
            distinct_pairs: pairs.iter().filter(|p| **p).count(),
            rows_with_behaviour_prob: with_prob,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let d = Distribution::of(&[4.0, 1.0, 3.0, 2.0]);
        assert_eq!((d.min, d.max, d.mean), (1.0, 4.0, 2.5));
        assert_eq!((d.p25, d.median, d.p75), (1.75, 2.5, 3.25));
        assert!((d.std - 1.25f64.sqrt()).abs() < 1e-15);
    }
}

/// Per-dimension statistics of a vector quantity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct VectorStats {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

impl VectorStats {
    fn of<'a>(dim: usize, rows: impl Iterator<Item = &'a [f32]>) -> VectorStats {
        let (mut n, mut sum, mut sq) = (0.0f64, vec![0.0; dim], vec![0.0; dim]);
        let (mut min, mut max) = (vec![f64::INFINITY; dim], vec![f64::NEG_INFINITY; dim]);
        for r in rows {
            n += 1.0;
            for (k, x) in r.iter().enumerate() {
                let x = f64::from(*x);
                sum[k] += x;
                sq[k] += x * x;
                min[k] = min[k].min(x);
                max[k] = max[k].max(x);
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let std = sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| (q / n - m * m).max(0.0).sqrt())
            .collect();
        VectorStats { mean, std, min, max }
    }
}

/// What a continuous dataset looks like.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ContinuousSummary {
    #[serde(flatten)]
    pub episodes: EpisodeStats,
    pub observations: VectorStats,
    pub actions: VectorStats,
    /// Rows left out because their next observation is not in the data (an NPZ without
    /// `next_observations`: a row cut by a timeout or by the end of the file).
    #[serde(default)]
    pub dropped_rows: usize,
}

impl ContinuousSummary {
    pub fn of(d: &super::continuous::ContinuousDataset) -> ContinuousSummary {
        let steps = || d.episodes.iter().flat_map(|e| &e.steps);
        ContinuousSummary {
            episodes: EpisodeStats::of(&d.episodes),
            observations: VectorStats::of(d.observation_dim, steps().map(|s| s.state.as_slice())),
            actions: VectorStats::of(d.action_dim, steps().map(|s| s.action.as_slice())),
            dropped_rows: d.dropped_rows,
        }
    }
}
