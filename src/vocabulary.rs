//! The words the API, the database and the command line share: a job's status, a dataset's
//! kind, an algorithm's name and the error codes. Each is an enum whose spelling is written
//! once, in [`word!`], and that one spelling is what serde writes and reads, what the
//! database stores (TEXT, through `sqlx::Type`), what the OpenAPI document lists
//! (`utoipa::ToSchema`) and what the command line takes and `--help` shows (`clap::ValueEnum`).

use serde::{Deserialize, Serialize};

/// A string that is none of an enum's spellings.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} '{given}' (expected one of {choices})")]
pub struct UnknownWord {
    pub what: &'static str,
    pub given: String,
    pub choices: String,
}

/// Declare a vocabulary enum: `Variant = "spelling"` for each variant.
macro_rules! word {
    ($(#[$m:meta])* $what:literal, pub enum $name:ident { $($(#[$vm:meta])* $variant:ident = $text:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(
            Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord,
            Serialize, Deserialize, sqlx::Type, utoipa::ToSchema, clap::ValueEnum,
        )]
        pub enum $name {
            $($(#[$vm])* #[serde(rename = $text)] #[sqlx(rename = $text)] #[value(name = $text)] #[schema(rename = $text)] $variant),+
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The one spelling.
            pub fn as_str(self) -> &'static str {
                match self {
                    $($name::$variant => $text),+
                }
            }

            /// The spellings, comma-separated (for error messages).
            pub fn choices() -> String {
                Self::ALL.iter().map(|w| w.as_str()).collect::<Vec<_>>().join(", ")
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl std::str::FromStr for $name {
            type Err = UnknownWord;
            fn from_str(s: &str) -> Result<Self, UnknownWord> {
                Self::ALL.iter().copied().find(|w| w.as_str() == s).ok_or_else(|| UnknownWord {
                    what: $what,
                    given: s.to_string(),
                    choices: Self::choices(),
                })
            }
        }
    };
}

word! {
    /// Where a job is: `queued -> running -> succeeded | failed | canceled`.
    "status",
    pub enum JobStatus {
        Queued = "queued",
        Running = "running",
        Succeeded = "succeeded",
        Failed = "failed",
        Canceled = "canceled",
    }
}

impl JobStatus {
    /// Succeeded, failed or canceled: nothing will change it again.
    pub fn is_finished(self) -> bool {
        matches!(self, JobStatus::Succeeded | JobStatus::Failed | JobStatus::Canceled)
    }
}

word! {
    /// What a dataset holds, and so which algorithms take it and what a policy trained on it is.
    "dataset kind",
    pub enum DatasetKind {
        /// Integer states and actions (model-based BOPAH and the SPIBB benchmark's baselines).
        Tabular = "tabular",
        /// Real-valued observation and action vectors (AC-BOPAH and its baselines).
        Continuous = "continuous",
    }
}

word! {
    /// Every algorithm a job can run, as the API and the command line name it.
    "algorithm",
    pub enum Algorithm {
        /// Model-based BOPAH (§5).
        Bopah = "bopah",
        /// The MLE model's optimal policy.
        BasicRl = "basic-rl",
        /// Reward-adjusted MDP.
        Ramdp = "ramdp",
        /// Robust MDP over an L1 ball of models.
        RobustMdp = "robust-mdp",
        /// SPIBB (Pi_b-SPIBB).
        Spibb = "spibb",
        /// Pi_<=b-SPIBB.
        SpibbLeq = "spibb-leq",
        /// AC-BOPAH with state-dependent alpha (§6).
        AcBopah = "ac-bopah",
        /// AC-BOPAH with one alpha.
        AcBopahSingle = "ac-bopah-single",
        /// KL-regularised actor-critic at a fixed alpha.
        Klac = "klac",
        /// Behaviour cloning.
        Bc = "bc",
        /// VAE behaviour cloning.
        VaeBc = "vae-bc",
        /// Batch-constrained Q-learning.
        Bcq = "bcq",
        /// BEAR-QL.
        Bear = "bear",
    }
}

impl Algorithm {
    /// The kind of dataset it trains on.
    pub fn kind(self) -> DatasetKind {
        use Algorithm::*;
        match self {
            Bopah | BasicRl | Ramdp | RobustMdp | Spibb | SpibbLeq => DatasetKind::Tabular,
            AcBopah | AcBopahSingle | Klac | Bc | VaeBc | Bcq | Bear => DatasetKind::Continuous,
        }
    }

    /// The algorithms of one kind.
    pub fn of_kind(kind: DatasetKind) -> impl Iterator<Item = Algorithm> {
        Self::ALL.iter().copied().filter(move |a| a.kind() == kind)
    }

    /// The spellings of one kind's algorithms, comma-separated.
    pub fn choices_of(kind: DatasetKind) -> String {
        Self::of_kind(kind).map(|a| a.as_str()).collect::<Vec<_>>().join(", ")
    }
}

word! {
    /// Every error code the service answers with or stores on a failed job. The HTTP status of
    /// each is given where the API error is built (`api::error`); docs/api.md's table is
    /// checked against this list.
    "error code",
    pub enum ErrorCode {
        InvalidQuery = "invalid_query",
        InvalidId = "invalid_id",
        MalformedBody = "malformed_body",
        BadRequest = "bad_request",
        NotFound = "not_found",
        UnknownRoute = "unknown_route",
        MethodNotAllowed = "method_not_allowed",
        RequestTimeout = "request_timeout",
        DatasetInUse = "dataset_in_use",
        JobFinished = "job_finished",
        NoResult = "no_result",
        PayloadTooLarge = "payload_too_large",
        UriTooLong = "uri_too_long",
        UnsupportedMediaType = "unsupported_media_type",
        InvalidDataset = "invalid_dataset",
        EmptyDataset = "empty_dataset",
        UnsupportedKind = "unsupported_kind",
        InvalidRequest = "invalid_request",
        UnknownAlgorithm = "unknown_algorithm",
        UnsupportedAlgorithm = "unsupported_algorithm",
        InvalidParams = "invalid_params",
        StateOutOfRange = "state_out_of_range",
        ObservationShape = "observation_shape",
        MaxStatesExceeded = "max_states_exceeded",
        MaxActionsExceeded = "max_actions_exceeded",
        MaxStateActionPairsExceeded = "max_state_action_pairs_exceeded",
        MaxObservationDimExceeded = "max_observation_dim_exceeded",
        MaxActionDimExceeded = "max_action_dim_exceeded",
        HeadersTooLarge = "headers_too_large",
        Refused = "refused",
        ShuttingDown = "shutting_down",
        Internal = "internal",
        /// A job: its dataset was deleted before it ran.
        DatasetMissing = "dataset_missing",
        /// A job: canceled while it ran.
        Canceled = "canceled",
        /// A job: its process was killed during it more times than `--max-attempts` allows.
        Interrupted = "interrupted",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    #[test]
    fn serde_sqlx_and_clap_share_one_spelling() {
        for a in Algorithm::ALL {
            assert_eq!(serde_json::to_value(a).unwrap(), a.as_str());
            assert_eq!(serde_json::from_value::<Algorithm>(a.as_str().into()).unwrap(), *a);
            assert_eq!(a.to_possible_value().unwrap().get_name(), a.as_str());
            assert_eq!(a.as_str().parse::<Algorithm>().unwrap(), *a);
        }
        assert_eq!(Algorithm::ALL.len(), 13);
        assert_eq!(Algorithm::of_kind(DatasetKind::Tabular).count(), 6);
        let e = "ppo".parse::<Algorithm>().unwrap_err();
        assert!(e.to_string().contains("bopah, basic-rl"), "{e}");
        for s in JobStatus::ALL {
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
        }
        assert!(JobStatus::Canceled.is_finished() && !JobStatus::Running.is_finished());
    }
}
