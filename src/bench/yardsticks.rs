//! Figure 2's numbers under both yardsticks (paper §7.1; issue 12's protocol): per algorithm,
//! the final and the evaluation-averaged true return by its mean action and by its primary
//! rule (the best of 10 by its own critic where it has one: KLAC, AC-BOPAH, BCQ, BEAR; else the
//! mean action), and a reference algorithm minus each other one, paired by seed, with the
//! standard error of the paired differences.

use std::collections::BTreeMap;

use serde::Serialize;

use super::continuous_protocol::RunSummary;
use crate::rl::metrics::summarise;

/// Which return of an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Yardstick {
    /// The policy's own rule (best of 10 where it has a critic).
    Primary,
    MeanAction,
}

impl Yardstick {
    fn name(self) -> &'static str {
        match self {
            Yardstick::Primary => "primary (best of 10 by its own critic; BC, VAE-BC: mean action)",
            Yardstick::MeanAction => "mean action",
        }
    }
}

fn value(e: &crate::training::continuous::EvaluationPoint, y: Yardstick) -> f64 {
    match y {
        Yardstick::Primary => e.mean_return,
        Yardstick::MeanAction => e.mean_action_return.unwrap_or(e.mean_return),
    }
}

/// A run's final return and its return averaged over its evaluations.
fn final_and_average(r: &RunSummary, y: Yardstick) -> Option<(f64, f64)> {
    let last = r.evaluations.last()?;
    let average = r.evaluations.iter().map(|e| value(e, y)).sum::<f64>() / r.evaluations.len() as f64;
    Some((value(last, y), average))
}

/// Mean ± standard error over seeds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Estimate {
    pub mean: f64,
    pub std_error: f64,
    pub seeds: usize,
}

fn estimate(v: &[f64]) -> Estimate {
    let s = summarise(v);
    Estimate {
        mean: s.mean,
        std_error: s.standard_error,
        seeds: v.len(),
    }
}

/// One algorithm under one yardstick.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub algorithm: String,
    pub final_return: Estimate,
    pub average_return: Estimate,
    /// Each seed's final return: the numbers behind the paired differences.
    pub final_by_seed: BTreeMap<u64, f64>,
}

/// The reference minus one algorithm, over the seeds both have.
#[derive(Debug, Clone, Serialize)]
pub struct Paired {
    pub algorithm: String,
    pub final_difference: Estimate,
    pub average_difference: Estimate,
}

#[derive(Debug, Clone, Serialize)]
pub struct YardstickTable {
    pub yardstick: &'static str,
    pub rows: Vec<Row>,
    pub reference: Option<String>,
    pub paired: Vec<Paired>,
}

/// The tables for `algorithms` (in their order) from the kept runs, with `reference`'s paired
/// differences (when it has runs).
pub fn tables(runs: &[RunSummary], algorithms: &[String], reference: &str) -> Vec<YardstickTable> {
    [Yardstick::Primary, Yardstick::MeanAction]
        .into_iter()
        .map(|y| {
            let by_seed = |a: &str| -> BTreeMap<u64, (f64, f64)> {
                runs.iter()
                    .filter(|r| r.algorithm == a)
                    .filter_map(|r| final_and_average(r, y).map(|v| (r.seed, v)))
                    .collect()
            };
            let rows = algorithms
                .iter()
                .filter_map(|a| {
                    let seeds = by_seed(a);
                    let v: Vec<(f64, f64)> = seeds.values().copied().collect();
                    (!v.is_empty()).then(|| Row {
                        algorithm: a.clone(),
                        final_return: estimate(&v.iter().map(|x| x.0).collect::<Vec<_>>()),
                        average_return: estimate(&v.iter().map(|x| x.1).collect::<Vec<_>>()),
                        final_by_seed: seeds.into_iter().map(|(s, v)| (s, v.0)).collect(),
                    })
                })
                .collect();
            let own = by_seed(reference);
            let paired = algorithms
                .iter()
                .filter(|a| a.as_str() != reference && !own.is_empty())
                .filter_map(|a| {
                    let other = by_seed(a);
                    let d: Vec<(f64, f64)> = own
                        .iter()
                        .filter_map(|(s, mine)| other.get(s).map(|theirs| (mine.0 - theirs.0, mine.1 - theirs.1)))
                        .collect();
                    (!d.is_empty()).then(|| Paired {
                        algorithm: a.clone(),
                        final_difference: estimate(&d.iter().map(|x| x.0).collect::<Vec<_>>()),
                        average_difference: estimate(&d.iter().map(|x| x.1).collect::<Vec<_>>()),
                    })
                })
                .collect();
            YardstickTable {
                yardstick: y.name(),
                rows,
                reference: (!own.is_empty()).then(|| reference.to_string()),
                paired,
            }
        })
        .collect()
}

/// `mean ± s.e. (n seeds)`; one seed has no standard error to show.
fn pm(e: &Estimate) -> String {
    match e.seeds {
        1 => format!("{:.1} (1 seed)", e.mean),
        n => format!("{:.1} ± {:.1} ({n} seeds)", e.mean, e.std_error),
    }
}

/// The tables as markdown.
pub fn markdown(tables: &[YardstickTable]) -> String {
    let mut out = String::new();
    for t in tables {
        out.push_str(&format!("### {}\n\n", t.yardstick));
        out.push_str("| algorithm | final return | return averaged over the evaluations |\n| --- | --- | --- |\n");
        for r in &t.rows {
            out.push_str(&format!(
                "| {} | {} | {} |\n",
                r.algorithm,
                pm(&r.final_return),
                pm(&r.average_return)
            ));
        }
        let seeds: std::collections::BTreeSet<u64> =
            t.rows.iter().flat_map(|r| r.final_by_seed.keys().copied()).collect();
        out.push_str("\nFinal return by seed:\n\n| algorithm |");
        for s in &seeds {
            out.push_str(&format!(" seed {s} |"));
        }
        out.push_str(&format!("\n| --- |{}\n", " --- |".repeat(seeds.len())));
        for r in &t.rows {
            out.push_str(&format!("| {} |", r.algorithm));
            for s in &seeds {
                match r.final_by_seed.get(s) {
                    Some(v) => out.push_str(&format!(" {v:.1} |")),
                    None => out.push_str(" |"),
                }
            }
            out.push('\n');
        }
        if let Some(reference) = &t.reference {
            out.push_str(&format!(
                "\n{reference} minus each, paired by seed (mean ± s.e. of the differences):\n\n\
                 | algorithm | final | averaged over the evaluations |\n| --- | --- | --- |\n"
            ));
            for p in &t.paired {
                out.push_str(&format!(
                    "| {} | {} | {} |\n",
                    p.algorithm,
                    pm(&p.final_difference),
                    pm(&p.average_difference)
                ));
            }
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::training::continuous::EvaluationPoint;

    fn run(algorithm: &str, seed: u64, primary: &[f64], mean_action: &[f64]) -> RunSummary {
        RunSummary {
            algorithm: algorithm.into(),
            seed,
            seconds: 1.0,
            steps_per_second: 1.0,
            evaluations: primary
                .iter()
                .zip(mean_action)
                .enumerate()
                .map(|(i, (p, m))| EvaluationPoint {
                    step: (i as u64 + 1) * 10,
                    mean_return: *p,
                    std_error: 0.0,
                    episodes: 1,
                    mean_action_return: Some(*m),
                    mean_action_std_error: Some(0.0),
                    best_of_n_return: Some(*p),
                    best_of_n_std_error: Some(0.0),
                })
                .collect(),
            final_return: primary.last().copied(),
            xi: None,
            hypergradient_steps: 0,
            resumed_from: None,
            final_mean_action_return: mean_action.last().copied(),
            final_best_of_n_return: primary.last().copied(),
            final_critic_estimate: None,
            final_is_estimate: None,
            final_hypergradient: None,
            final_validation_probe: None,
            final_gradient_penalty: None,
            final_critic_values: None,
            validation_curve: Vec::new(),
            matmul_kernels: Vec::new(),
        }
    }

    #[test]
    fn paired_differences_use_the_seeds_both_have_and_each_yardstick() {
        let runs = vec![
            run("a", 0, &[1.0, 3.0], &[10.0, 30.0]),
            run("a", 1, &[2.0, 5.0], &[20.0, 50.0]),
            run("a", 2, &[9.0, 9.0], &[90.0, 90.0]),
            run("b", 0, &[0.0, 1.0], &[0.0, 10.0]),
            run("b", 1, &[1.0, 1.0], &[10.0, 10.0]),
        ];
        let algorithms = vec!["a".to_string(), "b".to_string()];
        let t = tables(&runs, &algorithms, "a");
        // Primary: a's finals 3, 5, 9; paired with b on seeds 0 and 1: 3 - 1 = 2, 5 - 1 = 4.
        assert_eq!(t[0].rows[0].final_return.seeds, 3);
        assert!((t[0].rows[0].final_return.mean - 17.0 / 3.0).abs() < 1e-12);
        let p = &t[0].paired[0];
        assert_eq!((p.algorithm.as_str(), p.final_difference.seeds), ("b", 2));
        assert!((p.final_difference.mean - 3.0).abs() < 1e-12);
        // s.e. of {2, 4}: sd sqrt(2) / sqrt(2) = 1.
        assert!((p.final_difference.std_error - 1.0).abs() < 1e-12);
        // Averages: a seed 0 = 2, b seed 0 = 0.5; a seed 1 = 3.5, b seed 1 = 1 -> 1.5, 2.5.
        assert!((p.average_difference.mean - 2.0).abs() < 1e-12);
        // Mean action: ten times the numbers.
        assert!((t[1].paired[0].final_difference.mean - 30.0).abs() < 1e-12);
        let md = markdown(&t);
        assert!(md.contains("a minus each, paired by seed"));
        // a's three seeds (finals 3, 5, 9: sd 3.06, s.e. 1.76); one seed shows no s.e.
        assert!(md.contains("| a | 5.7 ± 1.8 (3 seeds) |"), "{md}");
        // The finals by seed, b blank where it has no run.
        assert!(md.contains("| algorithm | seed 0 | seed 1 | seed 2 |"), "{md}");
        assert!(md.contains("| a | 3.0 | 5.0 | 9.0 |"), "{md}");
        assert!(md.contains("| b | 1.0 | 1.0 | |"), "{md}");
        let one = tables(&runs[..1], &algorithms[..1], "a");
        assert!(markdown(&one).contains("| a | 3.0 (1 seed) |"), "{}", markdown(&one));
    }
}
