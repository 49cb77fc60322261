//! Parameterisations of the state-dependent regularisation strength `alpha_xi(s)` (§5.2,
//! footnote 1, and eq. 13): tied (`alpha(s) = psi[s mod D]`, so `D = 1` is a global alpha and
//! `D = S` one alpha per state) or linear in given state features (`alpha(s) = xi . phi(s)`).

/// How `alpha(s)` depends on the parameters `psi in R^D`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlphaParameterisation {
    /// `alpha(s) = psi[s mod dof]`, the reference code's scheme.
    Tied { states: usize, dof: usize },
    /// `alpha(s) = sum_d psi[d] phi[s][d]`; `phi` is row-major `states * dof`.
    Features { states: usize, dof: usize, phi: Vec<f64> },
}

impl AlphaParameterisation {
    pub fn global(states: usize) -> Self {
        AlphaParameterisation::Tied { states, dof: 1 }
    }

    pub fn per_state(states: usize) -> Self {
        AlphaParameterisation::Tied { states, dof: states }
    }

    /// Number of parameters `D`.
    pub fn dof(&self) -> usize {
        match self {
            AlphaParameterisation::Tied { dof, .. } | AlphaParameterisation::Features { dof, .. } => *dof,
        }
    }

    pub fn states(&self) -> usize {
        match self {
            AlphaParameterisation::Tied { states, .. } | AlphaParameterisation::Features { states, .. } => *states,
        }
    }

    /// A short name for reports: `global`, `per-state`, `tied-D` or `features-D`.
    pub fn name(&self) -> String {
        match self {
            AlphaParameterisation::Tied { dof: 1, .. } => "global".into(),
            AlphaParameterisation::Tied { states, dof } if dof == states => "per-state".into(),
            AlphaParameterisation::Tied { dof, .. } => format!("tied-{dof}"),
            AlphaParameterisation::Features { dof, .. } => format!("features-{dof}"),
        }
    }

    /// `alpha(s)` for every state.
    pub fn alpha(&self, psi: &[f64]) -> Vec<f64> {
        match self {
            AlphaParameterisation::Tied { states, dof } => (0..*states).map(|s| psi[s % dof]).collect(),
            AlphaParameterisation::Features { states, dof, phi } => (0..*states)
                .map(|s| phi[s * dof..(s + 1) * dof].iter().zip(psi).map(|(f, p)| f * p).sum())
                .collect(),
        }
    }

    /// Chain rule: from `d f / d alpha(s)` to `d f / d psi_d = sum_s E[d, s] d f / d alpha(s)`.
    pub fn chain(&self, per_state: &[f64]) -> Vec<f64> {
        match self {
            AlphaParameterisation::Tied { dof, .. } => {
                let mut g = vec![0.0; *dof];
                for (s, v) in per_state.iter().enumerate() {
                    g[s % dof] += v;
                }
                g
            }
            AlphaParameterisation::Features { dof, phi, .. } => {
                let mut g = vec![0.0; *dof];
                for (s, v) in per_state.iter().enumerate() {
                    for d in 0..*dof {
                        g[d] += phi[s * dof + d] * v;
                    }
                }
                g
            }
        }
    }

    /// `E[d, s] = d alpha(s) / d psi_d` for one parameter, as a vector over states.
    pub fn jacobian_row(&self, d: usize) -> Vec<f64> {
        match self {
            AlphaParameterisation::Tied { states, dof } => {
                (0..*states).map(|s| if s % dof == d { 1.0 } else { 0.0 }).collect()
            }
            AlphaParameterisation::Features { states, dof, phi } => (0..*states).map(|s| phi[s * dof + d]).collect(),
        }
    }
}
