//! How hard the critics' gradient penalty binds: a read-only reading of trained networks.
//!
//! Every critic of §6.2 is trained with the authors' gradient penalty
//! `c mean_b max(||d f(x_b) / d x_b|| - L sqrt(dim x), 0)^2` ([`Mlp::gradient_penalty`]; `f` the
//! sum of the outputs). Where a critic's own slope is far above `L sqrt(dim)`, the penalty holds
//! it near the threshold and the critic no longer fits its targets' shape: on Pendulum at the
//! authors' `L = 30` the reward critic's input gradient is held at the threshold on almost every
//! sample, and its ranking of a state's actions runs against the true one (docs/results.md,
//! "The gradient penalty"). This module measures it: at given rows, the fraction whose
//! input-gradient norm exceeds the threshold, and the median of norm / threshold, pooled over
//! the networks (a critic's Q heads).

use super::mlp::{Mlp, MlpTape};

/// The penalty's reach over some rows of some networks.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct PenaltyBinding {
    /// Fraction of the (row, network) pairs whose input-gradient norm is above the threshold,
    /// where the penalty acts.
    pub above_threshold: f64,
    /// Median over those pairs of the input-gradient norm divided by the threshold.
    pub median_norm_ratio: f64,
}

/// The input-gradient norm of `f = sum of net's outputs` at each of `rows` rows of `x`.
pub fn input_gradient_norms(net: &Mlp, x: &[f32], rows: usize) -> Vec<f64> {
    let mut tape = MlpTape::default();
    let outputs = net.sizes[net.sizes.len() - 1];
    net.forward(x, rows, &mut tape);
    net.input_gradient(&mut tape, &vec![1.0; rows * outputs]);
    tape.input_grad
        .chunks(net.sizes[0])
        .map(|g| g.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt())
        .collect()
}

/// [`PenaltyBinding`] of `nets` at `rows` rows of `x` against `threshold`; `None` without rows
/// or networks.
pub fn penalty_binding(nets: &[Mlp], x: &[f32], rows: usize, threshold: f32) -> Option<PenaltyBinding> {
    if rows == 0 || nets.is_empty() {
        return None;
    }
    let threshold = f64::from(threshold);
    let mut ratios: Vec<f64> = nets
        .iter()
        .flat_map(|net| input_gradient_norms(net, x, rows))
        .map(|norm| norm / threshold)
        .collect();
    let above = ratios.iter().filter(|&&r| r > 1.0).count() as f64 / ratios.len() as f64;
    ratios.sort_by(f64::total_cmp);
    let n = ratios.len();
    let median = if n % 2 == 1 {
        ratios[n / 2]
    } else {
        (ratios[n / 2 - 1] + ratios[n / 2]) / 2.0
    };
    Some(PenaltyBinding {
        above_threshold: above,
        median_norm_ratio: median,
    })
}
