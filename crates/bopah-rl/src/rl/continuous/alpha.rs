//! The parameters `xi` of `alpha_xi(s) = xi . phi(s)` (paper eq. 13) and their ascent on the
//! hypergradient (§6.3). The ascent runs on log-parameters, which keeps `xi > 0` and so
//! `alpha(s) > 0` for features that are non-negative and sum to 1:
//!
//! - `Fixed`: KLAC, `xi` held constant (the paper's KLAC: `alpha = 1e2`);
//! - `Log` (the paper's profile): `xi_k = exp(theta_k)`, each starting at `log 1e2`, with
//!   optional bounds on `xi_k`; one parameter with `phi = 1` is AC-BOPAH (single alpha);
//! - `Reference` (the authors' code): `xi_k = exp(dep_k) exp(ind)`, `dep_k` in `[-log 2, log 2]`
//!   and `ind` in `[log 1.5, log 250]`, so each `xi_k` lies in `[0.75, 500]`; it starts at
//!   `dep = 0`, `ind = 0` (alpha = 1, clipped to 1.5 by the first update).
//!
//! Chain rule: `d rho / d theta_k = xi_k d rho / d xi_k`; for the reference profile
//! `d rho / d dep_k = xi_k d rho / d xi_k` and `d rho / d ind = sum_k xi_k d rho / d xi_k`.
//! The shared level `ind` carries the coherent part of the signal (the sum over features); the
//! authors' code feeds Adam the per-feature part scaled by [`REFERENCE_DEP_GRADIENT_SCALE`]
//! (0.1) and the shared part unscaled, and so does [`AlphaAscent::ascend`] (the scale is a
//! job parameter, so that an ablation can feed the per-feature part whole).

use crate::rl::adam::Adam;

/// How `xi` is parameterised.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum AlphaParameters {
    Fixed {
        xi: Vec<f64>,
    },
    Log {
        log_xi: Vec<f64>,
        bounds: Option<(f64, f64)>,
    },
    Reference {
        log_dep: Vec<f64>,
        log_ind: f64,
    },
}

/// Which end of its range a learned alpha is held at ([`AlphaParameters::pressed_bound`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlphaBound {
    Floor,
    Ceiling,
}

/// The factor on `d rho / d dep` fed to the reference profile's Adam (`ind`'s is 1).
pub const REFERENCE_DEP_GRADIENT_SCALE: f64 = 0.1;

/// Bounds of the reference profile's log-parameters.
pub const REFERENCE_DEP_BOUND: f64 = std::f64::consts::LN_2;
pub const REFERENCE_IND_BOUNDS: (f64, f64) = (0.405_465_108_108_164_4, 5.521_460_917_862_246); // ln 1.5, ln 250

impl AlphaParameters {
    /// `xi`.
    pub fn xi(&self) -> Vec<f64> {
        match self {
            AlphaParameters::Fixed { xi } => xi.clone(),
            AlphaParameters::Log { log_xi, .. } => log_xi.iter().map(|t| t.exp()).collect(),
            AlphaParameters::Reference { log_dep, log_ind } => log_dep.iter().map(|d| (d + log_ind).exp()).collect(),
        }
    }

    /// Number of entries of `xi` (`|xi|`, the number of features).
    pub fn len(&self) -> usize {
        match self {
            AlphaParameters::Fixed { xi } => xi.len(),
            AlphaParameters::Log { log_xi, .. } => log_xi.len(),
            AlphaParameters::Reference { log_dep, .. } => log_dep.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the hypergradient moves these parameters.
    pub fn is_learned(&self) -> bool {
        !matches!(self, AlphaParameters::Fixed { .. })
    }

    /// The ascended log-parameters, flat (`theta`, or `[dep..., ind]`); empty when fixed.
    pub fn log_parameters(&self) -> Vec<f64> {
        match self {
            AlphaParameters::Fixed { .. } => Vec::new(),
            AlphaParameters::Log { log_xi, .. } => log_xi.clone(),
            AlphaParameters::Reference { log_dep, log_ind } => {
                let mut p = log_dep.clone();
                p.push(*log_ind);
                p
            }
        }
    }

    /// Set the log-parameters (the layout of [`Self::log_parameters`]) and clip them.
    pub fn set_log_parameters(&mut self, p: &[f64]) {
        match self {
            AlphaParameters::Fixed { .. } => {}
            AlphaParameters::Log { log_xi, bounds } => {
                for (t, v) in log_xi.iter_mut().zip(p) {
                    *t = match bounds {
                        Some((lo, hi)) => v.clamp(lo.ln(), hi.ln()),
                        None => *v,
                    };
                }
            }
            AlphaParameters::Reference { log_dep, log_ind } => {
                let n = log_dep.len();
                for (d, v) in log_dep.iter_mut().zip(&p[..n]) {
                    *d = v.clamp(-REFERENCE_DEP_BOUND, REFERENCE_DEP_BOUND);
                }
                *log_ind = p[n].clamp(REFERENCE_IND_BOUNDS.0, REFERENCE_IND_BOUNDS.1);
            }
        }
    }

    /// What Adam ascends along: [`Self::log_gradient`], with the reference profile's `dep`
    /// entries scaled by `dep_scale` (the authors' [`REFERENCE_DEP_GRADIENT_SCALE`]).
    pub fn ascent_direction(&self, d_xi: &[f64], dep_scale: f64) -> Vec<f64> {
        let mut g = self.log_gradient(d_xi);
        if let AlphaParameters::Reference { log_dep, .. } = self {
            for x in &mut g[..log_dep.len()] {
                *x *= dep_scale;
            }
        }
        g
    }

    /// The bound that an ascent along `d_xi` (`d rho / d xi`) presses against: the end of its
    /// range where the parameters sit with the gradient pointing further out, so that the clip
    /// of [`Self::set_log_parameters`] holds them there. For the reference profile its shared
    /// level `ind` (the sum over features, which carries the coherent signal); for a bounded
    /// `Log` profile (single-alpha AC-BOPAH's one `xi`) every coordinate, pressed the same way.
    /// `None` inside the range, where the gradient points back in, and for fixed or unbounded
    /// parameters.
    pub fn pressed_bound(&self, d_xi: &[f64]) -> Option<AlphaBound> {
        let g = self.log_gradient(d_xi);
        let pressed = |v: f64, (lo, hi): (f64, f64), g: f64| {
            if v <= lo && g < 0.0 {
                Some(AlphaBound::Floor)
            } else if v >= hi && g > 0.0 {
                Some(AlphaBound::Ceiling)
            } else {
                None
            }
        };
        match self {
            AlphaParameters::Fixed { .. } | AlphaParameters::Log { bounds: None, .. } => None,
            AlphaParameters::Log {
                log_xi,
                bounds: Some((lo, hi)),
            } => {
                let mut each = log_xi.iter().zip(&g).map(|(v, g)| pressed(*v, (lo.ln(), hi.ln()), *g));
                let first = each.next()??;
                each.all(|b| b == Some(first)).then_some(first)
            }
            AlphaParameters::Reference { log_dep, log_ind } => {
                pressed(*log_ind, REFERENCE_IND_BOUNDS, g[log_dep.len()])
            }
        }
    }

    /// `d rho / d log-parameters` from `d rho / d xi`.
    pub fn log_gradient(&self, d_xi: &[f64]) -> Vec<f64> {
        let scaled: Vec<f64> = self.xi().iter().zip(d_xi).map(|(x, g)| x * g).collect();
        match self {
            AlphaParameters::Fixed { .. } => Vec::new(),
            AlphaParameters::Log { .. } => scaled,
            AlphaParameters::Reference { .. } => {
                let total = scaled.iter().sum();
                let mut g = scaled;
                g.push(total);
                g
            }
        }
    }
}

/// `alpha(s) = xi . phi(s)`.
pub fn alpha_at(xi: &[f64], phi: &[f64]) -> f64 {
    xi.iter().zip(phi).map(|(x, p)| x * p).sum()
}

/// The ascent of alpha's log-parameters: [`Adam`] (in f64) up eq. 17's hypergradient, then the
/// profile's clip. Serialised as its Adam state (checkpoints keep it).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(transparent)]
pub struct AlphaAscent {
    pub adam: Adam<f64>,
}

impl AlphaAscent {
    pub fn new(parameters: usize, learning_rate: f64) -> Self {
        AlphaAscent {
            adam: Adam::new(parameters, learning_rate),
        }
    }

    /// One ascent step of `alpha` along the hypergradient `d rho / d xi` (the reference
    /// profile's per-feature part scaled by `dep_scale`), then the clip.
    pub fn ascend(&mut self, alpha: &mut AlphaParameters, d_xi: &[f64], dep_scale: f64) {
        if !alpha.is_learned() {
            return;
        }
        let g = alpha.ascent_direction(d_xi, dep_scale);
        let mut p = alpha.log_parameters();
        self.adam.ascend(&mut p, &g);
        alpha.set_log_parameters(&p);
    }
}

#[cfg(test)]
mod tests {
    use super::{AlphaAscent, AlphaBound, AlphaParameters};

    /// Ascend along a constant `d rho / d xi` until the clip holds the parameters.
    fn ascended(mut alpha: AlphaParameters, d_xi: &[f64]) -> AlphaParameters {
        let mut ascent = AlphaAscent::new(alpha.log_parameters().len(), 0.1);
        for _ in 0..500 {
            ascent.ascend(&mut alpha, d_xi, 1.0);
        }
        alpha
    }

    #[test]
    fn a_bound_is_pressed_where_the_ascent_ends_at_the_clip_and_the_gradient_still_points_out() {
        let reference = AlphaParameters::Reference {
            log_dep: vec![0.0; 3],
            log_ind: 0.0,
        };
        let single = AlphaParameters::Log {
            log_xi: vec![0.0],
            bounds: Some((0.75, 500.0)),
        };
        for (start, down, up) in [
            (reference, vec![-1.0, -2.0, -0.5], vec![1.0, 0.5, 0.2]),
            (single, vec![-1.0], vec![1.0]),
        ] {
            let flip = |g: &[f64]| g.iter().map(|x| -x).collect::<Vec<f64>>();
            let floor = ascended(start.clone(), &down);
            let xi = floor.xi();
            assert!(xi.iter().all(|x| *x < 1.0), "held low: {xi:?}");
            assert_eq!(floor.pressed_bound(&down), Some(AlphaBound::Floor), "{floor:?}");
            assert_eq!(floor.pressed_bound(&flip(&down)), None, "pointing back in");
            let ceiling = ascended(start.clone(), &up);
            assert!(ceiling.xi().iter().all(|x| *x > 100.0), "{ceiling:?}");
            assert_eq!(ceiling.pressed_bound(&up), Some(AlphaBound::Ceiling));
            assert_eq!(ceiling.pressed_bound(&flip(&up)), None);
            // Inside the range (a few steps from alpha 1): nothing pressed either way.
            let mut inside = start.clone();
            let mut ascent = AlphaAscent::new(inside.log_parameters().len(), 0.1);
            for _ in 0..5 {
                ascent.ascend(&mut inside, &up, 1.0);
            }
            assert_eq!((inside.pressed_bound(&up), inside.pressed_bound(&down)), (None, None));
        }
        // Fixed (KLAC) and the unbounded paper profile have no bound to press.
        let fixed = AlphaParameters::Fixed { xi: vec![1.0] };
        assert_eq!(fixed.pressed_bound(&[-1.0]), None);
        let paper = ascended(
            AlphaParameters::Log {
                log_xi: vec![0.0; 2],
                bounds: None,
            },
            &[-1.0, -1.0],
        );
        assert_eq!(paper.pressed_bound(&[-1.0, -1.0]), None);
    }
}
