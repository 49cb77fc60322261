//! The service's own words: a job's status and the error codes, declared with the algorithm
//! crate's [`bopah_rl::word!`] plus `sqlx::Type`, so that serde, the database (TEXT), the OpenAPI
//! document and the command line share one spelling. The words the algorithms share (a dataset's
//! kind, an algorithm's name) come from [`bopah_rl::vocabulary`].

pub use bopah_rl::vocabulary::{Algorithm, DatasetKind, UnknownWord};

bopah_rl::word! {
    sqlx;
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

bopah_rl::word! {
    sqlx;
    /// What an API key may do within its tenant; each role may do all the earlier ones may
    /// (the order is the declaration's).
    "role",
    pub enum Role {
        /// Read: list, get, download, stream events, act.
        Reader = "reader",
        /// And write: upload, submit, cancel, delete.
        Member = "member",
        /// And the server's metrics.
        Admin = "admin",
    }
}

impl JobStatus {
    /// Succeeded, failed or canceled: nothing will change it again.
    pub fn is_finished(self) -> bool {
        matches!(self, JobStatus::Succeeded | JobStatus::Failed | JobStatus::Canceled)
    }
}

bopah_rl::word! {
    sqlx;
    /// Every error code the service answers with or stores on a failed job. The HTTP status of
    /// each is given where the API error is built (`api::error`); docs/api.md's table is
    /// checked against this list.
    "error code",
    pub enum ErrorCode {
        InvalidQuery = "invalid_query",
        InvalidId = "invalid_id",
        MalformedBody = "malformed_body",
        BadRequest = "bad_request",
        MissingApiKey = "missing_api_key",
        InvalidApiKey = "invalid_api_key",
        RevokedApiKey = "revoked_api_key",
        Forbidden = "forbidden",
        NotFound = "not_found",
        UnknownRoute = "unknown_route",
        MethodNotAllowed = "method_not_allowed",
        DatasetInUse = "dataset_in_use",
        JobFinished = "job_finished",
        JobNotFinished = "job_not_finished",
        IdempotencyKeyReused = "idempotency_key_reused",
        InvalidHeader = "invalid_header",
        NoResult = "no_result",
        PayloadTooLarge = "payload_too_large",
        QuotaBytesExceeded = "quota_bytes_exceeded",
        QuotaDatasetsExceeded = "quota_datasets_exceeded",
        QuotaActiveJobsExceeded = "quota_active_jobs_exceeded",
        QuotaStepsExceeded = "quota_steps_exceeded",
        RateLimited = "rate_limited",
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
    fn serde_and_clap_share_one_spelling() {
        for s in JobStatus::ALL {
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
            assert_eq!(s.to_possible_value().unwrap().get_name(), s.as_str());
        }
        for c in ErrorCode::ALL {
            assert_eq!(serde_json::to_value(c).unwrap(), c.as_str());
            assert_eq!(c.as_str().parse::<ErrorCode>().unwrap(), *c);
        }
        assert!(JobStatus::Canceled.is_finished() && !JobStatus::Running.is_finished());
    }
}
