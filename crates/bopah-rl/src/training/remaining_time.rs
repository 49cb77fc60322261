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
//! batches run faster than a step's small products, so that first estimate errs long, until
//! the first hypergradient's first piece is done: while a hypergradient runs, the estimate is
//! the rest of it at its own pace plus what is due after it
//! ([`RemainingTime::eta_during_hypergradient`]), so it falls between the pieces' reports.
//!
//! The costs are those of the recent past, not of the whole attempt: a run that shares its core
//! with other work for hours slows down and speeds up with it. Each cost is measured over the
//! last one to two blocks of [`PLAIN_BLOCK`] plain steps or [`HYPERGRADIENT_BLOCK`]
//! hypergradients (the block under way and the one before it).

/// Plain steps per block of the recent rate.
pub const PLAIN_BLOCK: u64 = 1000;
/// Hypergradient steps per block of their recent cost.
pub const HYPERGRADIENT_BLOCK: u64 = 5;

/// Sums over the block under way and the one before it.
#[derive(Debug, Clone, Copy, Default)]
struct Recent {
    /// Seconds, floating-point operations and count.
    current: (f64, u64, u64),
    previous: (f64, u64, u64),
}

impl Recent {
    fn add(&mut self, seconds: f64, flops: u64, block: u64) {
        if self.current.2 == block {
            self.previous = self.current;
            self.current = (0.0, 0, 0);
        }
        self.current.0 += seconds;
        self.current.1 += flops;
        self.current.2 += 1;
    }

    fn sums(&self) -> (f64, u64, u64) {
        (
            self.current.0 + self.previous.0,
            self.current.1 + self.previous.1,
            self.current.2 + self.previous.2,
        )
    }
}

/// Wall time and arithmetic of the recent steps of this attempt.
#[derive(Debug, Clone, Default)]
pub struct RemainingTime {
    /// The steps without a hypergradient.
    plain: Recent,
    /// The steps with one (their operations are not counted).
    hyper: Recent,
}

impl RemainingTime {
    /// One step took `seconds` and `flops` (on this thread), with a hypergradient or not.
    pub fn record(&mut self, seconds: f64, flops: u64, hypergradient: bool) {
        if hypergradient {
            self.hyper.add(seconds, 0, HYPERGRADIENT_BLOCK);
        } else {
            self.plain.add(seconds, flops, PLAIN_BLOCK);
        }
    }

    /// Seconds left for `steps` more steps, `hypergradients` of them with a hypergradient of
    /// about `hypergradient_flops` floating-point operations; `None` before a plain step is
    /// measured.
    pub fn eta(&self, steps: u64, hypergradients: u64, hypergradient_flops: u64) -> Option<f64> {
        let per_step = self.per_step()?;
        let per_hypergradient = self.per_hypergradient(per_step).unwrap_or_else(|| {
            let (seconds, flops, _) = self.plain.sums();
            if flops > 0 {
                hypergradient_flops as f64 * seconds / flops as f64
            } else {
                0.0
            }
        });
        Some(steps as f64 * per_step + hypergradients as f64 * per_hypergradient)
    }

    /// Seconds left while a hypergradient is under way, `done` of its `total` validation
    /// trajectories taken in `elapsed` seconds: the rest of this one at its own pace, then
    /// `steps` more steps and `hypergradients` more hypergradients, at their measured costs or,
    /// before any hypergradient has finished, at this one's pace. So the estimate falls while a
    /// hypergradient runs, and the first one corrects the arithmetic's guess as soon as its
    /// first piece is done. `None` before a plain step is measured or a piece is done.
    pub fn eta_during_hypergradient(
        &self,
        (steps, hypergradients): (u64, u64),
        elapsed: f64,
        (done, total): (usize, usize),
    ) -> Option<f64> {
        let per_step = self.per_step()?;
        if done == 0 {
            return None;
        }
        let this_one = elapsed * total as f64 / done as f64;
        let per_hypergradient = self.per_hypergradient(per_step).unwrap_or(this_one);
        Some((this_one - elapsed) + steps as f64 * per_step + hypergradients as f64 * per_hypergradient)
    }

    /// Seconds per plain step, once one is measured.
    fn per_step(&self) -> Option<f64> {
        let (seconds, _, n) = self.plain.sums();
        (n > 0).then(|| seconds / n as f64)
    }

    /// Seconds per hypergradient (its step's time less a plain step's), once one is measured.
    fn per_hypergradient(&self, per_step: f64) -> Option<f64> {
        let (seconds, _, n) = self.hyper.sums();
        (n > 0).then(|| (seconds / n as f64 - per_step).max(0.0))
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

    #[test]
    fn the_costs_are_those_of_the_last_blocks() {
        let mut t = RemainingTime::default();
        // 3 blocks of steps at 0.5 s, then the machine gets busy: 1.5 blocks at 1 s. The rate
        // of the attempt would be 0.65 s; the last two blocks are all at 1 s.
        for _ in 0..3 * PLAIN_BLOCK {
            t.record(0.5, 1_000, false);
        }
        assert_eq!(t.eta(10, 0, 0), Some(5.0));
        for _ in 0..PLAIN_BLOCK + PLAIN_BLOCK / 2 {
            t.record(1.0, 1_000, false);
        }
        assert_eq!(t.eta(10, 0, 0), Some(10.0));
        // Half a block later the window holds the block before (all 1 s) and the new one.
        for _ in 0..PLAIN_BLOCK / 2 {
            t.record(0.25, 1_000, false);
        }
        let expected = (PLAIN_BLOCK as f64 * 1.0 + (PLAIN_BLOCK / 2) as f64 * (1.0 + 0.25)) / (2 * PLAIN_BLOCK) as f64;
        assert_eq!(t.eta(1, 0, 0), Some(expected));
        // Hypergradients the same way: 5 of 10.25 s (10 s each beyond a step), then 5 of 20.25 s
        // and 2 of 30.25 s: the window is the last 7, at (5 x 20 + 2 x 30) / 7 each.
        for seconds in [10.25; 5].into_iter().chain([20.25; 5]).chain([30.25; 2]) {
            t.record(seconds, 0, true);
        }
        let (step, hyper) = (expected, (5.0 * 20.25 + 2.0 * 30.25) / 7.0 - expected);
        assert!(
            (t.eta(0, 1, 0).unwrap() - hyper).abs() < 1e-9,
            "{:?} vs {hyper}",
            t.eta(0, 1, 0)
        );
        assert!((t.eta(2, 0, 0).unwrap() - 2.0 * step).abs() < 1e-12);
    }

    #[test]
    fn during_a_hypergradient_the_rest_falls_with_its_pieces() {
        let mut t = RemainingTime::default();
        assert_eq!(
            t.eta_during_hypergradient((10, 1), 1.0, (1, 4)),
            None,
            "no step measured"
        );
        for _ in 0..4 {
            t.record(0.5, 1_000_000_000, false);
        }
        assert_eq!(t.eta_during_hypergradient((10, 1), 0.0, (0, 4)), None, "no piece done");
        // The first hypergradient: 1 of 4 pieces in 3 s, so 12 s for it, 9 s of it left; then
        // 10 steps (5 s) and 1 more hypergradient at this one's pace (12 s).
        assert_eq!(t.eta_during_hypergradient((10, 1), 3.0, (1, 4)), Some(9.0 + 5.0 + 12.0));
        // Later in the same one, at the same pace: 3 s left of it.
        assert_eq!(t.eta_during_hypergradient((10, 1), 9.0, (3, 4)), Some(3.0 + 5.0 + 12.0));
        // Once one is measured (10 s), the later ones cost that; this one still at its own pace.
        t.record(10.5, 7, true);
        assert_eq!(t.eta_during_hypergradient((10, 1), 4.0, (2, 4)), Some(4.0 + 5.0 + 10.0));
    }
}
