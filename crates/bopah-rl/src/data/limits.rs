//! How large a dataset the service takes: the number of states and actions of a tabular
//! dataset, their product (every tabular table the algorithms build is `S x A`), and the
//! lengths of a continuous dataset's observation and action vectors. An upload declares these
//! (`?states=`, an id, an array's shape) in a few bytes, so they are checked against the
//! configured limits before anything is sized by them: memory and time spent on a request are
//! then bounded by its length and these limits, never by a count the body merely claims.

/// One of the limits, named as its `bopah serve` flag (its error code is `api::error::limit_code`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limit {
    States,
    Actions,
    StateActionPairs,
    ObservationDim,
    ActionDim,
}

impl Limit {
    /// The `bopah serve` flag that sets it.
    pub fn flag(self) -> &'static str {
        match self {
            Limit::States => "--max-states",
            Limit::Actions => "--max-actions",
            Limit::StateActionPairs => "--max-state-action-pairs",
            Limit::ObservationDim => "--max-observation-dim",
            Limit::ActionDim => "--max-action-dim",
        }
    }
}

/// The configured limits (`bopah serve --max-states ...`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatasetLimits {
    pub max_states: usize,
    pub max_actions: usize,
    pub max_state_action_pairs: usize,
    pub max_observation_dim: usize,
    pub max_action_dim: usize,
}

impl Default for DatasetLimits {
    /// The service's defaults: 10^6 states, 10^3 actions, 4 x 10^6 pairs (32 MB per `S x A`
    /// table of f64), 4,096 observation and 256 action dimensions.
    fn default() -> Self {
        DatasetLimits {
            max_states: 1_000_000,
            max_actions: 1_000,
            max_state_action_pairs: 4_000_000,
            max_observation_dim: 4_096,
            max_action_dim: 256,
        }
    }
}

/// A size past its limit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} {value} exceeds this server's limit of {limit} ({flag})", flag = kind.flag())]
pub struct LimitExceeded {
    pub kind: Limit,
    /// What was counted, for the message ("states", "state x action pairs", ...).
    pub what: &'static str,
    pub value: u128,
    pub limit: usize,
}

impl DatasetLimits {
    /// No limits: for re-reading a dataset the service already accepted.
    pub const NONE: DatasetLimits = DatasetLimits {
        max_states: usize::MAX,
        max_actions: usize::MAX,
        max_state_action_pairs: usize::MAX,
        max_observation_dim: usize::MAX,
        max_action_dim: usize::MAX,
    };

    fn check(kind: Limit, what: &'static str, value: u128, limit: usize) -> Result<(), LimitExceeded> {
        if value > limit as u128 {
            Err(LimitExceeded {
                kind,
                what,
                value,
                limit,
            })
        } else {
            Ok(())
        }
    }

    /// `states` states (if known) and `actions` actions (if known), and their product.
    pub fn check_tabular(&self, states: Option<usize>, actions: Option<usize>) -> Result<(), LimitExceeded> {
        if let Some(s) = states {
            Self::check(Limit::States, "states", s as u128, self.max_states)?;
        }
        if let Some(a) = actions {
            Self::check(Limit::Actions, "actions", a as u128, self.max_actions)?;
        }
        if let (Some(s), Some(a)) = (states, actions) {
            let pairs = s as u128 * a as u128;
            Self::check(
                Limit::StateActionPairs,
                "state x action pairs",
                pairs,
                self.max_state_action_pairs,
            )?;
        }
        Ok(())
    }

    pub fn check_observation_dim(&self, dim: usize) -> Result<(), LimitExceeded> {
        Self::check(
            Limit::ObservationDim,
            "observation dimensions",
            dim as u128,
            self.max_observation_dim,
        )
    }

    pub fn check_action_dim(&self, dim: usize) -> Result<(), LimitExceeded> {
        Self::check(Limit::ActionDim, "action dimensions", dim as u128, self.max_action_dim)
    }

    pub fn check_continuous(&self, observation_dim: usize, action_dim: usize) -> Result<(), LimitExceeded> {
        self.check_observation_dim(observation_dim)?;
        self.check_action_dim(action_dim)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_product_is_checked_without_overflow() {
        let l = DatasetLimits {
            max_state_action_pairs: 100,
            ..DatasetLimits::NONE
        };
        assert!(l.check_tabular(Some(10), Some(10)).is_ok());
        let e = l.check_tabular(Some(usize::MAX), Some(usize::MAX)).unwrap_err();
        assert_eq!(e.kind, Limit::StateActionPairs);
        assert_eq!(e.value, usize::MAX as u128 * usize::MAX as u128);
        assert!(DatasetLimits::NONE.check_tabular(Some(usize::MAX), Some(1)).is_ok());
    }

    #[test]
    fn each_limit_names_its_flag_and_code() {
        let e = DatasetLimits::default().check_tabular(Some(1 << 40), None).unwrap_err();
        assert_eq!(e.kind, Limit::States);
        assert!(e.to_string().contains("--max-states"), "{e}");
        let e = DatasetLimits::default().check_continuous(3, 257).unwrap_err();
        assert_eq!(e.kind, Limit::ActionDim);
    }
}
