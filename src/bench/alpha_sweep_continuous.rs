//! `bopah bench alpha-sweep-continuous --out DIR`: the continuous Figure 1. Does the validation
//! signal track the truth? BOPAH's premise (§4.1, §6) is that the validation-return estimates
//! peak where the true return does and that the hypergradient points towards that peak.
//!
//! Each alpha of the grid trains single-alpha AC-BOPAH with alpha frozen at that value (the
//! `paper` profile's log parameter, no bounds, a warm-up longer than the run), so that the
//! valid critic is trained beside the policy but alpha never moves, on the Pendulum data of
//! `bench pendulum` (the same protocol, runs kept and resumed the same way, in `runs/`). After
//! the last step each run records the true return under both yardsticks (the mean action, and
//! the best of 10 draws by the reward critic), the valid critic's estimate `V_valid(s_0)`, the
//! clipped-IS estimate of the validation return, and the hypergradient `d rho_valid / d alpha`
//! at that alpha. Writes `sweep.json`, `sweep.md` (mean ± standard error over seeds per alpha)
//! and `sweep.svg`/`.png` (three panels against alpha), beside `bench pendulum`'s own outputs.

use anyhow::Result;
use serde::Serialize;
use serde_json::{json, Value};

use super::continuous_protocol::{run as run_protocol, ContinuousBench, RunSummary, RunVariant};
use super::plot::{line_panels, Panel, Series};
use crate::rl::continuous::validation_probe::{ValidCriticReading, ValidationProbe};
use crate::rl::metrics::summarise;
use crate::vocabulary::Algorithm;

/// The label of alpha `a`'s runs.
pub fn label(alpha: f64) -> String {
    format!("alpha-{alpha}")
}

/// One frozen-alpha variant per alpha: single-alpha AC-BOPAH from `alpha` with no hypergradient
/// step (the warm-up outlasts `steps`).
pub fn variants(alphas: &[f64], steps: u64) -> Vec<RunVariant> {
    alphas
        .iter()
        .map(|&a| RunVariant {
            label: label(a),
            algorithm: Algorithm::AcBopahSingle,
            params: json!({"profile": "paper", "alpha_init": a, "hypergradient_warmup": steps + 1}),
        })
        .collect()
}

/// Mean ± standard error over seeds of one quantity (`None` when no run has it).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct OverSeeds {
    pub mean: f64,
    pub std_error: f64,
    pub seeds: usize,
}

/// Mean ± standard error of the values present (`None` when none is).
pub fn over_seeds(values: impl Iterator<Item = Option<f64>>) -> Option<OverSeeds> {
    let v: Vec<f64> = values.flatten().collect();
    (!v.is_empty()).then(|| {
        let s = summarise(&v);
        OverSeeds {
            mean: s.mean,
            std_error: s.standard_error,
            seeds: v.len(),
        }
    })
}

/// One alpha of the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SweepPoint {
    pub alpha: f64,
    /// True return at the end, best of 10 by the reward critic (the authors' yardstick).
    pub best_of_n_return: Option<OverSeeds>,
    /// True return at the end, mean action.
    pub mean_action_return: Option<OverSeeds>,
    /// The valid critic's `V_valid(s_0)` over the validation trajectories (discounted).
    pub critic_estimate: Option<OverSeeds>,
    /// Clipped per-decision IS estimate of the validation return (discounted).
    pub is_estimate: Option<OverSeeds>,
    /// `d rho_valid / d alpha` at this alpha.
    pub hypergradient: Option<OverSeeds>,
    /// Seeds whose hypergradient is positive (alpha should grow).
    pub positive_hypergradients: usize,
    /// Weighted per-decision IS estimate of the validation return (unclipped ratios).
    pub weighted_is: Option<OverSeeds>,
    /// Effective number of validation trajectories behind the IS estimates.
    pub effective_trajectories: Option<OverSeeds>,
    /// The valid critic and the hypergradient at each LCB width the probes read.
    pub by_kappa: Vec<KappaPoint>,
}

/// The valid critic reduced by one LCB width, over seeds.
#[derive(Debug, Clone, Serialize)]
pub struct KappaPoint {
    pub kappa: f32,
    pub value: Option<OverSeeds>,
    pub hypergradient: Option<OverSeeds>,
    pub positive_hypergradients: usize,
}

fn kappa_points(of: &[&RunSummary]) -> Vec<KappaPoint> {
    let probes: Vec<&ValidationProbe> = of.iter().filter_map(|r| r.final_validation_probe.as_ref()).collect();
    let mut kappas: Vec<f32> = probes.iter().flat_map(|p| p.readings.iter().map(|r| r.kappa)).collect();
    kappas.sort_by(f32::total_cmp);
    kappas.dedup();
    kappas
        .into_iter()
        .map(|kappa| {
            let readings: Vec<_> = probes.iter().filter_map(|p| p.at(kappa)).collect();
            let gradient = |r: &&ValidCriticReading| r.hypergradient.first().copied();
            KappaPoint {
                kappa,
                value: over_seeds(readings.iter().map(|r| Some(r.value))),
                hypergradient: over_seeds(readings.iter().map(gradient)),
                positive_hypergradients: readings.iter().filter_map(gradient).filter(|g| *g > 0.0).count(),
            }
        })
        .collect()
}

/// The sweep's points from the protocol's kept runs.
pub fn sweep_points(alphas: &[f64], runs: &[RunSummary]) -> Vec<SweepPoint> {
    alphas
        .iter()
        .map(|&a| {
            let of: Vec<&RunSummary> = runs.iter().filter(|r| r.algorithm == label(a)).collect();
            let gradient = |r: &&RunSummary| r.final_hypergradient.as_ref().and_then(|g| g.first().copied());
            SweepPoint {
                alpha: a,
                best_of_n_return: over_seeds(of.iter().map(|r| r.final_best_of_n_return)),
                mean_action_return: over_seeds(of.iter().map(|r| r.final_mean_action_return)),
                critic_estimate: over_seeds(of.iter().map(|r| r.final_critic_estimate)),
                is_estimate: over_seeds(of.iter().map(|r| r.final_is_estimate)),
                hypergradient: over_seeds(of.iter().map(gradient)),
                positive_hypergradients: of.iter().filter_map(gradient).filter(|g| *g > 0.0).count(),
                weighted_is: over_seeds(
                    of.iter()
                        .map(|r| r.final_validation_probe.as_ref().map(|p| p.weighted_is)),
                ),
                effective_trajectories: over_seeds(
                    of.iter()
                        .map(|r| r.final_validation_probe.as_ref().map(|p| p.effective_trajectories)),
                ),
                by_kappa: kappa_points(&of),
            }
        })
        .collect()
}

/// `mean ± s.e.` with `digits` decimals (the mean alone for one seed; empty for none).
pub fn cell_with(v: &Option<OverSeeds>, digits: usize) -> String {
    match v {
        Some(s) if s.seeds > 1 => format!("{:.digits$} ± {:.digits$}", s.mean, s.std_error),
        Some(s) => format!("{:.digits$}", s.mean),
        None => String::new(),
    }
}

fn cell(v: &Option<OverSeeds>) -> String {
    cell_with(v, 1)
}

/// The sweep as a Markdown table.
pub fn sweep_table(points: &[SweepPoint]) -> String {
    let mut md = String::from(
        "| alpha | true return, best of 10 | true return, mean action | valid critic V(s_0) | clipped-IS estimate | hypergradient d rho / d alpha | seeds with a positive hypergradient |\n| --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for p in points {
        let seeds = p.best_of_n_return.map_or(0, |s| s.seeds);
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} of {seeds} |\n",
            p.alpha,
            cell(&p.best_of_n_return),
            cell(&p.mean_action_return),
            cell(&p.critic_estimate),
            cell(&p.is_estimate),
            gradient_cell(&p.hypergradient),
            p.positive_hypergradients,
        ));
    }
    md
}

/// A hypergradient's `mean ± s.e.` in scientific notation.
pub fn gradient_cell(v: &Option<OverSeeds>) -> String {
    match v {
        Some(s) if s.seeds > 1 => format!("{:.3e} ± {:.1e}", s.mean, s.std_error),
        Some(s) => format!("{:.3e}", s.mean),
        None => String::new(),
    }
}

/// The probes' readings as a Markdown table: per alpha, the weighted IS estimate, the effective
/// trajectories, and the valid critic's value and hypergradient at each LCB width.
pub fn probe_table(points: &[SweepPoint]) -> String {
    let mut kappas: Vec<f32> = points.iter().flat_map(|p| p.by_kappa.iter().map(|k| k.kappa)).collect();
    kappas.sort_by(f32::total_cmp);
    kappas.dedup();
    let mut md = String::from("| alpha | weighted IS | effective trajectories |");
    for k in &kappas {
        md.push_str(&format!(" valid LCB, kappa {k} | hypergradient, kappa {k} |"));
    }
    md.push_str(&format!("\n|{}\n", " --- |".repeat(3 + 2 * kappas.len())));
    for p in points {
        md.push_str(&format!(
            "| {} | {} | {} |",
            p.alpha,
            cell(&p.weighted_is),
            cell(&p.effective_trajectories)
        ));
        for k in &kappas {
            match p.by_kappa.iter().find(|b| b.kappa == *k) {
                Some(b) => md.push_str(&format!(
                    " {} | {} ({} of {} positive) |",
                    cell(&b.value),
                    gradient_cell(&b.hypergradient),
                    b.positive_hypergradients,
                    b.hypergradient.map_or(0, |h| h.seeds)
                )),
                None => md.push_str(" | |"),
            }
        }
        md.push('\n');
    }
    md
}

fn series(label: &str, points: &[SweepPoint], f: impl Fn(&SweepPoint) -> Option<OverSeeds>) -> Series {
    Series {
        label: label.into(),
        points: points
            .iter()
            .filter_map(|p| f(p).map(|s| (p.alpha, s.mean, s.std_error)))
            .collect(),
    }
}

/// Run (or load) every alpha's runs through the Pendulum protocol, then write the sweep.
pub fn run(protocol: &ContinuousBench, alphas: &[f64]) -> Result<Value> {
    let cfg = ContinuousBench {
        algorithms: alphas.iter().map(|&a| label(a)).collect(),
        variants: variants(alphas, protocol.steps),
        ..protocol.clone()
    };
    let result = run_protocol(&cfg)?;
    let runs: Vec<RunSummary> = serde_json::from_value(result["runs"].clone())?;
    let points = sweep_points(alphas, &runs);
    let md = format!(
        "{}\nThe validation signal read after the last step (runs kept before the probe existed have none):\n\n{}",
        sweep_table(&points),
        probe_table(&points)
    );
    std::fs::write(cfg.out.join("sweep.md"), md)?;
    line_panels(
        &cfg.out.join("sweep.svg"),
        &[
            Panel {
                title: format!("true return after {} steps (mean ± s.e. over seeds)", cfg.steps),
                x_label: "alpha (frozen)".into(),
                y_label: "undiscounted return".into(),
                log_x: true,
                y_floor: None,
                legend_below: true,
                series: vec![
                    series("best of 10", &points, |p| p.best_of_n_return),
                    series("mean action", &points, |p| p.mean_action_return),
                ],
            },
            Panel {
                title: "validation-return estimates (discounted)".into(),
                x_label: "alpha (frozen)".into(),
                y_label: "estimated validation return".into(),
                log_x: true,
                y_floor: None,
                legend_below: true,
                series: vec![
                    series("valid critic V(s_0)", &points, |p| p.critic_estimate),
                    series("clipped IS", &points, |p| p.is_estimate),
                    series("weighted IS", &points, |p| p.weighted_is),
                    series("valid critic, LCB kappa 4", &points, |p| {
                        p.by_kappa.iter().find(|k| k.kappa == 4.0).and_then(|k| k.value)
                    }),
                ],
            },
            Panel {
                title: "hypergradient d rho_valid / d alpha".into(),
                x_label: "alpha (frozen)".into(),
                y_label: "hypergradient".into(),
                log_x: true,
                y_floor: None,
                legend_below: false,
                series: vec![series("eq. 17-18 at the final step", &points, |p| p.hypergradient)],
            },
        ],
        3,
        (520, 420),
    )?;
    let out = json!({ "alphas": alphas, "points": points, "protocol": result });
    std::fs::write(cfg.out.join("sweep.json"), serde_json::to_string_pretty(&out)?)?;
    Ok(out)
}
