//! Summary statistics of an uploaded dataset, as `GET /v1/datasets/{id}` reports them: episode
//! lengths, the distribution of (undiscounted) episode returns, how episodes end, and visit
//! counts per state and per action.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::dataset::TabularDataset;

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

/// What the dataset looks like.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DatasetSummary {
    pub episode_lengths: Distribution,
    /// Sum of rewards per episode.
    pub returns: Distribution,
    /// Episodes whose last row is terminal / a timeout / neither (cut off by the log).
    pub terminal_episodes: usize,
    pub timeout_episodes: usize,
    pub open_episodes: usize,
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
        let lengths: Vec<f64> = d.episodes.iter().map(|e| e.steps.len() as f64).collect();
        let returns: Vec<f64> = d
            .episodes
            .iter()
            .map(|e| e.steps.iter().map(|s| s.reward).sum())
            .collect();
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
        let last = |f: fn(&super::dataset::LoggedStep) -> bool| {
            d.episodes.iter().filter(|e| e.steps.last().is_some_and(f)).count()
        };
        let terminal_episodes = last(|s| s.terminal);
        let timeout_episodes = last(|s| s.timeout && !s.terminal);
        DatasetSummary {
            episode_lengths: Distribution::of(&lengths),
            returns: Distribution::of(&returns),
            terminal_episodes,
            timeout_episodes,
            open_episodes: d.episodes.len() - terminal_episodes - timeout_episodes,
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
