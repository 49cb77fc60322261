//! `bopah bench ablation --out DIR`: which of the authors' details of AC-BOPAH matter (issue 12
//! §1)? AC-BOPAH with every detail (the `reference` profile, 10 RBF centres on Pendulum) beside
//! one variant per detail, each with that one detail turned back to what the project did before
//! it took the authors' code, on the Pendulum data and through the protocol of `bench pendulum`
//! (runs kept in `runs/` and resumed the same way). The variants:
//!
//! | label | the detail turned off |
//! | --- | --- |
//! | `bootstrap-per-minibatch` | bootstrap weights fixed per dataset sample (redrawn per minibatch) |
//! | `no-kl-total-loss` | the KL critic's total loss |
//! | `discount-outside-clip` | ln gamma inside the importance weights' clip |
//! | `alpha-from-100` | alpha starting at 1 (from 100) |
//! | `no-shared-level` | `xi_k = exp(dep_k + ind)` with its clips (one free, unbounded log-coefficient per feature, the `paper` profile's parameterisation, from 1 with the reference weights) |
//! | `centres-20` | 10 centres (the 20 of the MuJoCo runs) |
//! | `trajectories-5` | the hypergradient over the protocol's trajectory count (over 5, as the first short runs) |
//!
//! Two of the details need no run. The 0.1 on the per-feature gradient is a no-op under Adam,
//! whose step `m_hat / (sqrt(v_hat) + eps)` is the same for a gradient scaled by any c > 0 but
//! for eps, which becomes eps / c (`tests/reference_details.rs` measures it). And the best of 10
//! is a yardstick every run already reports beside the mean action.
//!
//! The ablation runs a shorter schedule than Figure 2's (by default 2x10^4 steps: the
//! hypergradient every 50 steps after 10^4, over 10 validation trajectories, so about as many
//! alpha steps as Figure 2's 2x10^5 make), so that its 24 runs fit in hours. Writes
//! `ablation.md` and `ablation.json` beside the protocol's outputs: per variant, where alpha
//! ended and the hypergradient's sign at the end, then both yardsticks' tables with the full
//! setting minus each variant, paired by seed.

use anyhow::Result;
use serde::Serialize;
use serde_json::{json, Value};

use super::alpha_sweep_continuous::{cell_with, gradient_cell, over_seeds, OverSeeds};
use super::continuous_protocol::{run as run_protocol, ContinuousBench, RunSummary, RunVariant};
use super::yardsticks;
use crate::vocabulary::Algorithm;

/// The label of the run with every detail: the protocol's own AC-BOPAH.
pub const FULL: &str = "ac-bopah";

/// One detail turned off.
#[derive(Debug, Clone)]
pub struct Ablated {
    pub label: &'static str,
    pub params: Value,
    /// The detail, as the table names it.
    pub detail: &'static str,
}

/// The variants, in the order they run.
pub fn ablated() -> Vec<Ablated> {
    vec![
        Ablated {
            label: "bootstrap-per-minibatch",
            params: json!({"bootstrap": "per_minibatch"}),
            detail: "bootstrap weights fixed per dataset sample",
        },
        Ablated {
            label: "no-kl-total-loss",
            params: json!({"kl_total_loss": false}),
            detail: "the KL critic's total loss",
        },
        Ablated {
            label: "discount-outside-clip",
            params: json!({"importance_weights": "discount_outside_clip"}),
            detail: "ln gamma inside the importance weights' clip",
        },
        Ablated {
            label: "alpha-from-100",
            params: json!({"alpha_init": 100.0}),
            detail: "alpha starting at 1",
        },
        Ablated {
            label: "no-shared-level",
            params: json!({"profile": "paper", "alpha_init": 1.0, "importance_weights": "discount_inside_clip"}),
            detail: "the shared level and clips of xi_k = exp(dep_k + ind)",
        },
        Ablated {
            label: "centres-20",
            params: json!({"centres": 20}),
            detail: "10 RBF centres",
        },
        Ablated {
            label: "trajectories-5",
            params: json!({"hypergradient_trajectories": 5}),
            detail: "the hypergradient over more validation trajectories",
        },
    ]
}

/// The protocol's variants for [`ablated`].
pub fn variants() -> Vec<RunVariant> {
    ablated()
        .into_iter()
        .map(|a| RunVariant {
            label: a.label.into(),
            algorithm: Algorithm::AcBopah,
            params: a.params,
        })
        .collect()
}

/// Every run's labels: the full setting first.
pub fn labels() -> Vec<String> {
    std::iter::once(FULL.to_string())
        .chain(ablated().into_iter().map(|a| a.label.to_string()))
        .collect()
}

/// Where one variant's alpha went.
#[derive(Debug, Clone, Serialize)]
pub struct AlphaOutcome {
    pub label: String,
    pub detail: String,
    pub runs: usize,
    /// The mean of `xi` at the end.
    pub xi_mean: Option<OverSeeds>,
    /// The smallest and largest `xi_k` at the end, over seeds.
    pub xi_min: Option<OverSeeds>,
    pub xi_max: Option<OverSeeds>,
    /// `sum_k xi_k d rho / d xi_k` at the end: the derivative of the validation return along
    /// a common scaling of every `xi_k` (the shared level's gradient).
    pub level_gradient: Option<OverSeeds>,
    /// Runs whose level gradient at the end is positive (alpha should grow).
    pub level_gradient_positive: usize,
}

fn level_gradient(r: &RunSummary) -> Option<f64> {
    let (xi, g) = (r.xi.as_ref()?, r.final_hypergradient.as_ref()?);
    Some(xi.iter().zip(g).map(|(x, d)| x * d).sum())
}

/// Each label's alpha outcome from the kept runs.
pub fn alpha_outcomes(runs: &[RunSummary]) -> Vec<AlphaOutcome> {
    let details = ablated();
    labels()
        .into_iter()
        .map(|label| {
            let of: Vec<&RunSummary> = runs.iter().filter(|r| r.algorithm == label).collect();
            let xi = |f: fn(&[f64]) -> f64| over_seeds(of.iter().map(|r| r.xi.as_deref().map(f)));
            AlphaOutcome {
                detail: details
                    .iter()
                    .find(|a| a.label == label)
                    .map_or("every detail of the authors' code".into(), |a| {
                        format!("without {}", a.detail)
                    }),
                runs: of.len(),
                xi_mean: xi(|x| x.iter().sum::<f64>() / x.len() as f64),
                xi_min: xi(|x| x.iter().copied().fold(f64::INFINITY, f64::min)),
                xi_max: xi(|x| x.iter().copied().fold(f64::NEG_INFINITY, f64::max)),
                level_gradient: over_seeds(of.iter().map(|r| level_gradient(r))),
                level_gradient_positive: of.iter().filter_map(|r| level_gradient(r)).filter(|g| *g > 0.0).count(),
                label,
            }
        })
        .collect()
}

/// The alpha outcomes as a Markdown table.
pub fn alpha_table(outcomes: &[AlphaOutcome]) -> String {
    let mut md = String::from(
        "| run | what it runs | runs | mean xi at the end | smallest xi_k | largest xi_k | level gradient sum_k xi_k d rho / d xi_k at the end | runs with it positive |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for o in outcomes {
        let gradient = gradient_cell(&o.level_gradient);
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {gradient} | {} of {} |\n",
            o.label,
            o.detail,
            o.runs,
            cell_with(&o.xi_mean, 2),
            cell_with(&o.xi_min, 2),
            cell_with(&o.xi_max, 2),
            o.level_gradient_positive,
            o.runs,
        ));
    }
    md
}

/// Run (or load) every variant through the Pendulum protocol, then write the ablation.
pub fn run(protocol: &ContinuousBench) -> Result<Value> {
    let cfg = ContinuousBench {
        algorithms: labels(),
        variants: variants(),
        ..protocol.clone()
    };
    let result = run_protocol(&cfg)?;
    let runs: Vec<RunSummary> = serde_json::from_value(result["runs"].clone())?;
    let outcomes = alpha_outcomes(&runs);
    let tables = yardsticks::tables(&runs, &cfg.algorithms, FULL);
    let md = format!(
        "## Where alpha went\n\n{}\n## The true return\n\n`{FULL}` is the run with every detail; each difference is it minus the run without one detail, paired by seed (positive: the detail helped).\n\n{}",
        alpha_table(&outcomes),
        yardsticks::markdown(&tables)
    );
    std::fs::write(cfg.out.join("ablation.md"), md)?;
    let out = json!({ "alpha": outcomes, "yardsticks": tables, "protocol": result });
    std::fs::write(cfg.out.join("ablation.json"), serde_json::to_string_pretty(&out)?)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_variant_turns_off_one_detail_that_a_job_takes() {
        let labels = labels();
        let mut unique = labels.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), labels.len(), "labels are distinct");
        for a in ablated() {
            for key in a.params.as_object().unwrap().keys() {
                assert!(
                    crate::data::continuous_params::takes_parameter(Algorithm::AcBopah, key),
                    "{}: {key}",
                    a.label
                );
            }
            let spec = crate::data::continuous_params::continuous_job_spec(Algorithm::AcBopah, &a.params, 100)
                .unwrap_or_else(|e| panic!("{}: {e}", a.label));
            let full =
                crate::data::continuous_params::continuous_job_spec(Algorithm::AcBopah, &Value::Null, 100).unwrap();
            assert_ne!(spec.fingerprint(0), full.fingerprint(0), "{} is another job", a.label);
        }
    }

    #[test]
    fn the_level_gradient_is_the_sum_of_the_log_gradients() {
        let r = RunSummary {
            algorithm: "ac-bopah".into(),
            seed: 0,
            seconds: 1.0,
            steps_per_second: 1.0,
            evaluations: Vec::new(),
            final_return: None,
            xi: Some(vec![2.0, 0.5]),
            hypergradient_steps: 3,
            resumed_from: None,
            final_mean_action_return: None,
            final_best_of_n_return: None,
            final_critic_estimate: None,
            final_is_estimate: None,
            final_hypergradient: Some(vec![-1.0, 6.0]),
            final_validation_probe: None,
            final_gradient_penalty: None,
            final_critic_values: None,
            validation_curve: Vec::new(),
            matmul_kernels: Vec::new(),
        };
        // 2 x -1 + 0.5 x 6 = 1.
        assert_eq!(level_gradient(&r), Some(1.0));
        let o = &alpha_outcomes(&[r])[0];
        assert_eq!((o.label.as_str(), o.runs, o.level_gradient_positive), (FULL, 1, 1));
        assert_eq!(o.xi_mean.unwrap().mean, 1.25);
        assert_eq!((o.xi_min.unwrap().mean, o.xi_max.unwrap().mean), (0.5, 2.0));
    }
}
