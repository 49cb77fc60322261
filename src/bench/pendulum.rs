//! `bopah bench pendulum --out DIR`: the paper's Figure 2 protocol on Pendulum. A SAC
//! behaviour policy trained for `behaviour_steps`, `episodes` episodes of it, then each
//! algorithm on the same data for every seed through the very function a service job runs
//! ([`run_continuous_job`]: 80/20 split by trajectory, evaluation every `eval_interval` steps).
//! Runs go in parallel, one thread each. Writes `results.json`, `curves.csv`, the learning-curve
//! plot (mean ± standard error of the true return over seeds) and the alpha(s) heat map over
//! (theta, theta-dot) with the RBF centres marked.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{json, Value};

use super::pendulum_data::behaviour_episodes;
use super::plot::{heat_map, line_panels, Panel, Series};
use crate::data::continuous::{ContinuousDataset, ContinuousStep};
use crate::data::continuous_params::{continuous_job_spec, takes_parameter};
use crate::data::episodes::Episode;
use crate::jobs::continuous::{run_continuous_job, ContinuousReport, EvaluationPoint};
use crate::rl::continuous::alpha::alpha_at;
use crate::rl::envs::pendulum::PendulumVersion;

/// Settings.
#[derive(Debug, Clone)]
pub struct PendulumBench {
    pub version: PendulumVersion,
    pub episodes: usize,
    pub behaviour_steps: usize,
    pub algorithms: Vec<String>,
    pub seeds: u64,
    pub steps: u64,
    pub eval_interval: u64,
    pub eval_episodes: usize,
    /// Extra job params (JSON object), each given to the runs whose algorithm takes it.
    pub params: Value,
    pub jobs: usize,
    pub out: PathBuf,
}

/// One run's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub algorithm: String,
    pub seed: u64,
    pub seconds: f64,
    pub steps_per_second: f64,
    pub evaluations: Vec<EvaluationPoint>,
    pub final_return: Option<f64>,
    pub xi: Option<Vec<f64>>,
    pub hypergradient_steps: usize,
}

/// The dataset as an upload would give it.
pub fn as_dataset(episodes: &[Vec<crate::rl::continuous::collect::ContinuousStep>]) -> ContinuousDataset {
    ContinuousDataset {
        observation_dim: episodes[0][0].state.len(),
        action_dim: episodes[0][0].action.len(),
        episodes: episodes
            .iter()
            .enumerate()
            .map(|(e, steps)| Episode {
                id: e.to_string(),
                steps: steps
                    .iter()
                    .enumerate()
                    .map(|(t, s)| ContinuousStep {
                        step: Some(t as i64),
                        state: s.state.clone(),
                        action: s.action.clone(),
                        reward: f64::from(s.reward),
                        next_state: s.next_state.clone(),
                        terminal: s.terminal,
                        timeout: s.timeout,
                    })
                    .collect(),
            })
            .collect(),
    }
}

fn env_name(v: PendulumVersion) -> &'static str {
    match v {
        PendulumVersion::V0 => "pendulum-v0",
        PendulumVersion::V1 => "pendulum-v1",
    }
}

/// The alpha(s) heat map of one AC-BOPAH run over (theta, theta-dot).
fn alpha_heat_map(report: &ContinuousReport, path: &std::path::Path, title: &str) -> Result<()> {
    let Some(alpha) = &report.alpha else { return Ok(()) };
    let Some(features) = &alpha.features else { return Ok(()) };
    let (n_theta, n_dot) = (61, 41);
    let thetas: Vec<f64> = (0..n_theta)
        .map(|i| -std::f64::consts::PI + 2.0 * std::f64::consts::PI * i as f64 / (n_theta - 1) as f64)
        .collect();
    let dots: Vec<f64> = (0..n_dot)
        .map(|j| -8.0 + 16.0 * j as f64 / (n_dot - 1) as f64)
        .collect();
    let standardiser = &report.policy.observations;
    let values: Vec<Vec<f64>> = dots
        .iter()
        .map(|&d| {
            thetas
                .iter()
                .map(|&t| {
                    let s = standardiser.apply(&[t.cos() as f32, t.sin() as f32, d as f32]);
                    let phi = features.features(&s.iter().map(|&x| f64::from(x)).collect::<Vec<_>>());
                    alpha_at(&alpha.xi, &phi)
                })
                .collect()
        })
        .collect();
    // Centres back in raw units, placed on the grid's cell coordinates.
    let markers: Vec<(f64, f64, &str)> = features
        .centres
        .chunks(features.dim)
        .map(|c| {
            let raw: Vec<f64> = c
                .iter()
                .zip(standardiser.mean.iter().zip(&standardiser.std))
                .map(|(x, (m, s))| x * f64::from(*s) + f64::from(*m))
                .collect();
            let theta = raw[1].atan2(raw[0]);
            let x = (theta + std::f64::consts::PI) / (2.0 * std::f64::consts::PI) * (n_theta - 1) as f64;
            let y = (raw[2] + 8.0) / 16.0 * (n_dot - 1) as f64;
            (x, y, "x")
        })
        .collect();
    heat_map(path, title, "theta", "theta-dot", &thetas, &dots, &values, &markers)
}

pub fn run(cfg: &PendulumBench) -> Result<Value> {
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("creating {}", cfg.out.display()))?;
    let t = Instant::now();
    let (episodes, behaviour_mean, behaviour_std, _) =
        behaviour_episodes(cfg.version, cfg.behaviour_steps, cfg.episodes, 0);
    let dataset = as_dataset(&episodes);
    let data_seconds = t.elapsed().as_secs_f64();
    let mut runs: Vec<(String, u64)> = Vec::new();
    for a in &cfg.algorithms {
        for s in 0..cfg.seeds {
            runs.push((a.clone(), s));
        }
    }
    let pool = rayon::ThreadPoolBuilder::new().num_threads(cfg.jobs.max(1)).build()?;
    let outcomes: Vec<Result<(RunSummary, ContinuousReport)>> = pool.install(|| {
        runs.par_iter()
            .map(|(algorithm, seed)| {
                let mut params = json!({
                    "steps": cfg.steps,
                    "environment": env_name(cfg.version),
                    "eval_interval": cfg.eval_interval,
                    "eval_episodes": cfg.eval_episodes,
                    "max_action": 2.0,
                });
                if let (Some(extra), Some(p)) = (cfg.params.as_object(), params.as_object_mut()) {
                    for (k, v) in extra {
                        if takes_parameter(algorithm, k) {
                            p.insert(k.clone(), v.clone());
                        }
                    }
                }
                let spec = continuous_job_spec(algorithm, &params, dataset.episodes.len())
                    .map_err(|e| anyhow::anyhow!("{algorithm}: {e}"))?;
                let started = Instant::now();
                let report = run_continuous_job(
                    &dataset,
                    &spec,
                    *seed,
                    &mut |_| ControlFlow::Continue(()),
                    Default::default(),
                )
                .map_err(|_| anyhow::anyhow!("{algorithm} seed {seed} stopped"))?;
                let seconds = started.elapsed().as_secs_f64();
                eprintln!(
                    "{algorithm} seed {seed}: {seconds:.0} s, final return {:?}",
                    report.evaluations.last().map(|e| e.mean_return)
                );
                Ok((
                    RunSummary {
                        algorithm: algorithm.clone(),
                        seed: *seed,
                        seconds,
                        steps_per_second: cfg.steps as f64 / seconds,
                        final_return: report.evaluations.last().map(|e| e.mean_return),
                        evaluations: report.evaluations.clone(),
                        xi: report.alpha.as_ref().map(|a| a.xi.clone()),
                        hypergradient_steps: report.alpha.as_ref().map_or(0, |a| a.hypergradient_steps),
                    },
                    report,
                ))
            })
            .collect()
    });
    let mut summaries = Vec::new();
    let mut reports = Vec::new();
    for o in outcomes {
        let (s, r) = o?;
        summaries.push(s);
        reports.push(r);
    }

    // Learning curves: mean ± standard error over seeds at each evaluation step.
    let mut csv = String::from("algorithm,step,mean_return,std_error,seeds\n");
    let mut series = Vec::new();
    let mut table = Vec::new();
    for a in &cfg.algorithms {
        let runs: Vec<&RunSummary> = summaries.iter().filter(|s| &s.algorithm == a).collect();
        let steps: Vec<u64> = runs[0].evaluations.iter().map(|e| e.step).collect();
        let mut points = Vec::new();
        for (i, step) in steps.iter().enumerate() {
            let values: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.evaluations.get(i))
                .map(|e| e.mean_return)
                .collect();
            let n = values.len() as f64;
            let mean = values.iter().sum::<f64>() / n;
            let se = if n > 1.0 {
                (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt()
            } else {
                0.0
            };
            csv.push_str(&format!("{a},{step},{mean},{se},{}\n", values.len()));
            points.push((*step as f64, mean, se));
        }
        if let Some(&(_, mean, se)) = points.last() {
            table.push(json!({"algorithm": a, "final_mean_return": mean, "final_std_error": se,
                "steps_per_second": runs.iter().map(|r| r.steps_per_second).sum::<f64>() / runs.len() as f64}));
        }
        series.push(Series {
            label: a.clone(),
            points,
        });
    }
    series.push(Series {
        label: "behaviour".into(),
        points: vec![
            (cfg.eval_interval as f64, behaviour_mean, 0.0),
            (cfg.steps as f64, behaviour_mean, 0.0),
        ],
    });
    std::fs::write(cfg.out.join("curves.csv"), csv)?;
    line_panels(
        &cfg.out.join("learning_curves.svg"),
        &[Panel {
            title: format!(
                "{}: true return (mean ± s.e. over {} seeds), behaviour SAC {} steps",
                env_name(cfg.version),
                cfg.seeds,
                cfg.behaviour_steps
            ),
            x_label: "training steps".into(),
            y_label: "undiscounted return".into(),
            log_x: false,
            y_floor: None,
            series,
        }],
        1,
        (720, 480),
    )?;
    if let Some((i, _)) = summaries.iter().enumerate().find(|(_, s)| s.algorithm == "ac-bopah") {
        alpha_heat_map(
            &reports[i],
            &cfg.out.join("alpha_heat_map.svg"),
            &format!("alpha(s) of AC-BOPAH, seed {}", summaries[i].seed),
        )?;
    }
    let result = json!({
        "environment": env_name(cfg.version),
        "behaviour_steps": cfg.behaviour_steps,
        "episodes": cfg.episodes,
        "behaviour_return_mean": behaviour_mean,
        "behaviour_return_std": behaviour_std,
        "data_seconds": data_seconds,
        "steps": cfg.steps,
        "seeds": cfg.seeds,
        "params": cfg.params,
        "summary": table,
        "runs": summaries,
        "seconds": t.elapsed().as_secs_f64(),
    });
    std::fs::write(cfg.out.join("results.json"), serde_json::to_string_pretty(&result)?)?;
    Ok(result)
}
