//! How long a continuous run has left, from its own schedule. AC-BOPAH's hypergradient steps
//! (eq. 18 over every validation trajectory, every `H_f` steps after a warm-up, §6.3) cost far
//! more than a training step: on Pendulum at the authors' settings a run of 10^6 steps spends
//! about 9 hours in its steps and 20 in its 1,800 hypergradients, none of them in the warm-up.
//! A rate of steps per second measured during the warm-up would promise a third of the time.
//! So the estimate is `remaining steps x seconds per step + remaining hypergradients x seconds
//! per hypergradient` (the end-of-run validation probe counted as one more), each measured on
//! this attempt. Before the first hypergradient its cost is
//! estimated from its arithmetic: [`crate::rl::continuous::ac_bopah::AcBopah::hypergradient_flops`]
//! at the seconds per floating-point operation the training steps ran at (counted by
//! [`crate::rl::continuous::matmul::flops`] on the job's thread). Forward passes on large
//! batches run faster than a step's small products, so that first estimate errs long.

/// Wall time and arithmetic of the steps taken so far in this attempt.
#[derive(Debug, Clone, Default)]
pub struct RemainingTime {
    /// Seconds, floating-point operations and count of the steps without a hypergradient.
    plain: (f64, u64, u64),
    /// Seconds and count of the steps with one.
    hyper: (f64, u64),
}

impl RemainingTime {
    /// One step took `seconds` and `flops` (on this thread), with a hypergradient or not.
    pub fn record(&mut self, seconds: f64, flops: u64, hypergradient: bool) {
        if hypergradient {
            self.hyper.0 += seconds;
            self.hyper.1 += 1;
        } else {
            self.plain.0 += seconds;
            self.plain.1 += flops;
            self.plain.2 += 1;
        }
    }

    /// Seconds left for `steps` more steps, `hypergradients` of them with a hypergradient of
    /// about `hypergradient_flops` floating-point operations; `None` before a plain step is
    /// measured.
    pub fn eta(&self, steps: u64, hypergradients: u64, hypergradient_flops: u64) -> Option<f64> {
        let (seconds, flops, n) = self.plain;
        if n == 0 {
            return None;
        }
        let per_step = seconds / n as f64;
        let per_hypergradient = if self.hyper.1 > 0 {
            (self.hyper.0 / self.hyper.1 as f64 - per_step).max(0.0)
        } else if flops > 0 {
            hypergradient_flops as f64 * seconds / flops as f64
        } else {
            0.0
        };
        Some(steps as f64 * per_step + hypergradients as f64 * per_hypergradient)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rest_is_steps_at_their_rate_plus_hypergradients_at_theirs() {
        let mut t = RemainingTime::default();
        assert_eq!(t.eta(10, 0, 0), None, "nothing measured yet");
        // Four plain steps of 0.5 s and 1e9 operations each: 2e9 operations a second.
        for _ in 0..4 {
            t.record(0.5, 1_000_000_000, false);
        }
        assert_eq!(t.eta(100, 0, 0), Some(50.0));
        // Before any hypergradient: one of 6e10 operations costs 30 s.
        assert_eq!(t.eta(100, 2, 60_000_000_000), Some(50.0 + 2.0 * 30.0));
        // Then measured: a step with a hypergradient took 10.5 s, so a hypergradient 10 s.
        t.record(10.5, 7, true);
        assert_eq!(t.eta(100, 2, 60_000_000_000), Some(50.0 + 2.0 * 10.0));
    }
}
