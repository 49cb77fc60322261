//! A running job's speed and expected end, from the progress it reports: steps per second over
//! this attempt (measured from the first report, so a job resumed from a checkpoint is not
//! credited with the steps it skipped) and the seconds the remaining steps take at that rate.
//! For tabular BOPAH, whose total is its iteration cap, the estimate is an upper bound: it may
//! converge before.

/// Speed and end of a job, as `GET /v1/jobs/{id}` reports them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Rate {
    pub steps_per_second: Option<f64>,
    pub eta_seconds: Option<f64>,
}

/// The first report of this attempt, and the estimate from each later one.
#[derive(Debug, Clone, Default)]
pub struct RateEstimate {
    first: Option<(i64, f64)>,
}

impl RateEstimate {
    /// Observe `step` of `total` at `seconds` since the attempt began.
    pub fn observe(&mut self, step: i64, total: i64, seconds: f64) -> Rate {
        let (step0, t0) = *self.first.get_or_insert((step, seconds));
        let (done, elapsed) = (step - step0, seconds - t0);
        if done <= 0 || elapsed <= 0.0 {
            return Rate::default();
        }
        let rate = done as f64 / elapsed;
        Rate {
            steps_per_second: Some(rate),
            eta_seconds: (total >= step).then(|| (total - step) as f64 / rate),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rate_counts_from_the_first_report_and_the_eta_is_the_rest_at_that_rate() {
        let mut r = RateEstimate::default();
        // A run resumed at step 40,000 of 100,000: no rate from one report.
        assert_eq!(r.observe(40_000, 100_000, 3.0), Rate::default());
        let rate = r.observe(41_000, 100_000, 13.0);
        assert_eq!(rate.steps_per_second, Some(100.0));
        assert_eq!(rate.eta_seconds, Some(590.0));
        let done = r.observe(100_000, 100_000, 603.0);
        assert_eq!(done.eta_seconds, Some(0.0));
    }
}
