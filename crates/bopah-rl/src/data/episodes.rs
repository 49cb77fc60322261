//! Grouping uploaded rows into episodes with the rules every dataset kind shares: steps
//! strictly increasing within an episode (when given, and given for all its rows or none), and
//! nothing after an episode's terminal or timeout row. Rows of one episode need not be
//! adjacent; episodes keep the order of their first row.

use std::collections::HashMap;

use super::dataset::{err, DatasetError};

/// What the rules need to know of a row.
pub trait EpisodeStep {
    fn step(&self) -> Option<i64>;
    fn reward(&self) -> f64;
    fn terminal(&self) -> bool;
    fn timeout(&self) -> bool;
    /// The row is terminal or a timeout.
    fn ends(&self) -> bool {
        self.terminal() || self.timeout()
    }
}

/// One episode: its id as uploaded and its steps in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode<T> {
    pub id: String,
    pub steps: Vec<T>,
}

/// Episodes as rows arrive.
#[derive(Debug, Clone)]
pub struct EpisodeGrouper<T> {
    index: HashMap<String, usize>,
    pub episodes: Vec<Episode<T>>,
}

impl<T> Default for EpisodeGrouper<T> {
    fn default() -> Self {
        EpisodeGrouper {
            index: HashMap::new(),
            episodes: Vec::new(),
        }
    }
}

impl<T: EpisodeStep> EpisodeGrouper<T> {
    /// Add row `row` (1-based, for errors) of episode `id`.
    pub fn push(&mut self, row: usize, id: String, step: T) -> Result<(), DatasetError> {
        let i = match self.index.get(&id) {
            Some(&i) => i,
            None => {
                self.index.insert(id.clone(), self.episodes.len());
                self.episodes.push(Episode { id, steps: Vec::new() });
                self.episodes.len() - 1
            }
        };
        let ep = &mut self.episodes[i];
        if let Some(last) = ep.steps.last() {
            if last.ends() {
                return Err(err(
                    row,
                    "episode",
                    format!("episode {} already ended (terminal or timeout) before this row", ep.id),
                ));
            }
            if let (Some(prev), Some(cur)) = (last.step(), step.step()) {
                if cur <= prev {
                    return Err(err(
                        row,
                        "step",
                        format!(
                            "step {cur} does not increase within episode {} (previous {prev})",
                            ep.id
                        ),
                    ));
                }
            }
            if last.step().is_some() != step.step().is_some() {
                return Err(err(
                    row,
                    "step",
                    format!("episode {} mixes rows with and without `step`", ep.id),
                ));
            }
        }
        ep.steps.push(step);
        Ok(())
    }
}
