//! What a finished continuous job cautions its user about: readings of the run which say that
//! its policy deserves less trust than its curves suggest, each with what to change.
//!
//! Three so far. The critics' gradient penalty (§6.2's critics with the authors'
//! `c mean max(||dQ/d[s, a]|| - L sqrt(dim), 0)^2`) binding on most samples of a critic at the
//! last evaluation ([`ContinuousCurvePoint::gradient_penalty`]). Held at the threshold, a critic
//! whose own slope is steeper no longer follows its targets' shape: on Pendulum at the authors'
//! `L = 30` the reward critic then ranked a state's actions against their true order, which
//! turned the best-of-n rule and the actor's objective (eq. 16) around (docs/results.md, "The
//! gradient penalty binds on Pendulum"). And a learned alpha held at the end of its range by
//! the clip, with the final hypergradient (eq. 18) still pointing further out
//! ([`LearnedAlpha::pressed_bound`]): the tuning stopped at the range, not where the
//! validation signal levelled off (on Pendulum single-alpha AC-BOPAH ended so at the floor after
//! losing what it had learned; on Hopper it ended so with a good policy). And a reward critic
//! whose values at the data's own state-action pairs mostly lie outside the returns the rewards
//! allow at the last reading ([`ContinuousCurvePoint::critic_values`]): its targets fed on
//! their own extrapolation, so its ranking of actions and the actor trained on it rest on values
//! no policy has (BEAR-QL on Pendulum, whose return then fell far below the behaviour's).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::continuous::{ContinuousCurvePoint, ContinuousReport, LearnedAlpha};
use crate::rl::continuous::alpha::AlphaBound;
use crate::rl::continuous::critic_values::CriticValues;
use crate::rl::continuous::penalty_binding::PenaltyBinding;

/// A critic is cautioned about where more than this fraction of its samples has an input
/// gradient above the penalty's threshold.
pub const BINDING_FRACTION: f64 = 0.5;

/// A reward critic is cautioned about where more than this fraction of its values lies outside
/// the returns its rewards allow.
pub const OUT_OF_RANGE_FRACTION: f64 = 0.5;

/// What a caution is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum CautionCode {
    /// The gradient penalty binds on most of a critic's samples (`lipschitz` too small).
    GradientPenaltyBinds,
    /// The learned alpha ends at the floor or ceiling of its range, the hypergradient still
    /// pointing past it.
    AlphaAtBound,
    /// The reward critic's values at the data mostly lie outside the returns the rewards allow.
    CriticValuesOutOfRange,
}

/// One caution: a code for scripts, a sentence for people.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Caution {
    pub code: CautionCode,
    /// What was read, what it means and what to change.
    pub message: String,
}

/// The cautions of a finished run trained with the penalty's `lipschitz` over inputs of
/// `input_dim` coordinates (observation and action): [`penalty_cautions`], then
/// [`alpha_bound_caution`], then [`critic_values_caution`].
pub fn cautions(report: &ContinuousReport, lipschitz: f64, input_dim: usize) -> Vec<Caution> {
    let mut all = penalty_cautions(&report.validation_curve, lipschitz, input_dim);
    all.extend(report.alpha.as_ref().and_then(alpha_bound_caution));
    all.extend(critic_values_caution(&report.validation_curve));
    all
}

/// A reward critic whose values at the last point of `curve` that read them lie outside the
/// returns its rewards allow on more than [`OUT_OF_RANGE_FRACTION`] of the data's state-action
/// pairs.
pub fn critic_values_caution(curve: &[ContinuousCurvePoint]) -> Option<Caution> {
    let (step, v): (u64, CriticValues) = curve.iter().rev().find_map(|p| Some((p.step, p.critic_values?)))?;
    if v.out_of_bounds() <= OUT_OF_RANGE_FRACTION {
        return None;
    }
    Some(Caution {
        code: CautionCode::CriticValuesOutOfRange,
        message: format!(
            "at step {step} {:.0}% of the reward critic's values at the data's own state-action pairs lie \
             outside the discounted returns the rewards allow, [{:.1}, {:.1}] ({:.0}% above, {:.0}% below; \
             mean {:.1}): its targets fed on their own extrapolation, so its ranking of actions and the policy \
             trained on it rest on values no policy has. Expect another true return than the critic says; \
             compare with the run's earlier evaluations or a more conservative setting (on Pendulum BEAR-QL's \
             critic diverged so, to a mean above 2,800 against a bound of 0, and its return fell far below \
             the behaviour's)",
            100.0 * v.out_of_bounds(),
            v.low_bound,
            v.high_bound,
            100.0 * v.above_bound,
            100.0 * v.below_bound,
            v.mean,
        ),
    })
}

/// A learned alpha that the clip holds at an end of its range with the final hypergradient
/// pointing further out: `None` inside the range, for a fixed alpha, or without a probe.
pub fn alpha_bound_caution(alpha: &LearnedAlpha) -> Option<Caution> {
    let bound = alpha.pressed_bound?;
    let mean = alpha.xi.iter().sum::<f64>() / alpha.xi.len().max(1) as f64;
    let (end, way, reading) = match bound {
        AlphaBound::Floor => (
            "floor",
            "lower",
            "the validation data ask for less regularisation than the range allows. Compare the policy's \
             returns with a fixed alpha (KLAC) before trusting it: far from the data a valid critic can miss \
             what a lower alpha loses (on Pendulum single-alpha AC-BOPAH reached its floor this way after \
             losing what it had learned; `valid_conservatism` made its critic see the loss); on other data \
             the floor is simply the best alpha in the range",
        ),
        AlphaBound::Ceiling => (
            "ceiling",
            "higher",
            "the validation data favour staying as close to the behaviour policy as the range allows: \
             expect the behaviour's returns, not an improvement on them",
        ),
    };
    Some(Caution {
        code: CautionCode::AlphaAtBound,
        message: format!(
            "alpha ends at the {end} of its range (mean xi {mean:.3} after {} hypergradient steps) with the \
             final hypergradient still pointing {way}: the tuning stopped at the range, not where the \
             validation signal levelled off; {reading}",
            alpha.hypergradient_steps
        ),
    })
}

/// One caution per critic on which the penalty binds at the last point of `curve` that read
/// it.
pub fn penalty_cautions(curve: &[ContinuousCurvePoint], lipschitz: f64, input_dim: usize) -> Vec<Caution> {
    let Some(point) = curve.iter().rev().find(|p| p.gradient_penalty.is_some()) else {
        return Vec::new();
    };
    let binding = point.gradient_penalty.expect("found above");
    let threshold = lipschitz * (input_dim as f64).sqrt();
    [("reward", binding.reward), ("KL", binding.kl), ("valid", binding.valid)]
        .into_iter()
        .filter_map(|(critic, b)| Some((critic, b?)))
        .filter(|(_, b)| b.above_threshold > BINDING_FRACTION)
        .map(|(critic, b): (&str, PenaltyBinding)| Caution {
            code: CautionCode::GradientPenaltyBinds,
            message: format!(
                "the gradient penalty binds on {:.0}% of the {critic} critic's samples at step {} (median \
             input-gradient norm {:.2} times the threshold lipschitz sqrt(dim) = {lipschitz} sqrt({input_dim}) = \
             {threshold:.1}): held there, the critic cannot follow its targets' slope and may rank actions \
             against their true order; train again with a larger `lipschitz` (on Pendulum the authors' 30 \
             bound the reward critic this way and 300 did not)",
                100.0 * b.above_threshold,
                point.step,
                b.median_norm_ratio,
            ),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::continuous::ac_bopah::CriticPenaltyBinding;

    fn point(step: u64, reward: f64, kl: f64, valid: Option<f64>) -> ContinuousCurvePoint {
        let b = |above| PenaltyBinding {
            above_threshold: above,
            median_norm_ratio: 0.5 + above,
        };
        ContinuousCurvePoint {
            step,
            critic_estimate: None,
            is_estimate: None,
            xi_mean: None,
            gradient_penalty: Some(CriticPenaltyBinding {
                reward: Some(b(reward)),
                kl: Some(b(kl)),
                valid: valid.map(b),
            }),
            critic_values: None,
        }
    }

    fn values(step: u64, above: f64, below: f64) -> ContinuousCurvePoint {
        ContinuousCurvePoint {
            step,
            critic_estimate: None,
            is_estimate: None,
            xi_mean: None,
            gradient_penalty: None,
            critic_values: Some(CriticValues {
                mean: 2861.0,
                above_bound: above,
                below_bound: below,
                high_bound: 0.0,
                low_bound: -1600.0,
            }),
        }
    }

    #[test]
    fn a_reward_critic_mostly_outside_the_returns_its_rewards_allow_is_cautioned_at_the_last_reading() {
        // Earlier readings do not count; a last point without one defers to the one before it.
        let mut curve = vec![values(10, 0.0, 0.0), values(20, 0.96, 0.0)];
        curve.push(point(30, 0.0, 0.0, None));
        let c = critic_values_caution(&curve).expect("96% above the bound");
        assert_eq!(c.code, CautionCode::CriticValuesOutOfRange);
        for part in [
            "step 20",
            "96% of the reward critic's",
            "[-1600.0, 0.0]",
            "96% above, 0% below",
            "mean 2861.0",
        ] {
            assert!(c.message.contains(part), "{part}: {}", c.message);
        }
        let c = critic_values_caution(&[values(10, 0.2, 0.4)]).expect("60% outside");
        assert!(
            c.message.contains("60% of") && c.message.contains("20% above, 40% below"),
            "{}",
            c.message
        );
        // Exactly at the fraction is not more than it, and an earlier reading is not the last.
        assert!(critic_values_caution(&[values(10, 0.3, 0.2)]).is_none());
        assert!(critic_values_caution(&[values(10, 0.9, 0.0), values(20, 0.1, 0.0)]).is_none());
        assert!(critic_values_caution(&[point(10, 0.0, 0.0, None)]).is_none());
    }

    #[test]
    fn a_critic_is_cautioned_about_where_most_of_its_samples_pass_the_threshold_at_the_last_reading() {
        // Earlier points do not count: only the last reading.
        let mut curve = vec![point(10, 0.9, 0.9, Some(0.9)), point(20, 0.97, 0.5, Some(0.2))];
        let c = penalty_cautions(&curve, 30.0, 4);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!(c[0].code, CautionCode::GradientPenaltyBinds);
        for part in ["97%", "reward critic", "step 20", "1.47 times", "= 60.0", "`lipschitz`"] {
            assert!(c[0].message.contains(part), "{part}: {}", c[0].message);
        }
        // Exactly at the fraction is not more than it.
        assert!(!c[0].message.contains("KL"));
        // A last point without a reading (BC-like) defers to the one before it.
        curve.push(ContinuousCurvePoint {
            gradient_penalty: None,
            ..point(30, 0.0, 0.0, None)
        });
        assert_eq!(penalty_cautions(&curve, 30.0, 4), c);
        let all = penalty_cautions(&[point(10, 0.6, 0.7, Some(0.8))], 30.0, 4);
        let critics: Vec<bool> = ["reward", "KL", "valid"]
            .iter()
            .zip(&all)
            .map(|(name, c)| c.message.contains(&format!("of the {name} critic's")))
            .collect();
        assert_eq!(critics, [true, true, true]);
        assert!(penalty_cautions(&[point(10, 0.1, 0.0, None)], 30.0, 4).is_empty());
        assert!(penalty_cautions(&[], 30.0, 4).is_empty());
    }
}
