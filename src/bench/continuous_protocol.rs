//! `bopah bench pendulum --out DIR` and `bopah bench mujoco --env TASK --out DIR`: the paper's
//! protocol of Figure 2 (Pendulum) and Figure 4 (MuJoCo, §7.2) in a [`ContinuousTask`]. A SAC
//! behaviour policy trained for `behaviour_steps`, `episodes` episodes of it, then each
//! algorithm on the same data for every seed through the very function a service job runs
//! ([`run_continuous_job_in`]: 80/20 split by trajectory, evaluation every `eval_interval` steps).
//! Runs go in parallel, one thread each; each finished run is kept in `runs/ALG-seedS.json`, and
//! a rerun with the same settings loads it instead of training again, and an unfinished run
//! resumes from the checkpoint it left in `runs/ALG-seedS.checkpoint` (every
//! `checkpoint_interval` steps, bit-identical to an uninterrupted run), so a benchmark
//! stopped part way loses at most that many steps of each run in flight. Writes
//! `behaviour.npz` (the data, D4RL's keys; its sha256 in the results) and `behaviour.json`,
//! which a later sitting reads instead of training SAC again ([`super::kept_behaviour`]),
//! `protocol.json` (the whole protocol's labels and seeds, [`super::protocol_record`]: a
//! sitting that runs a share of it summarises all of it), `results.json`,
//! `curves.csv`, `summary.md` (final and evaluation-averaged returns over
//! seeds), the learning-curve plot (mean ± standard error of the true return over seeds) and,
//! on Pendulum, the alpha(s) heat map over (theta, theta-dot) with the RBF centres marked.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::alpha_density::{alpha_against_density, AlphaDensity};
use super::continuous_task::ContinuousTask;
use super::kept_behaviour::{behaviour_settings, kept_or_trained, Behaviour};
use super::plot::{heat_map, line_panels, Panel, Series};
use super::protocol_record::{LabelSettings, ProtocolRecord};
use super::stop_signal;
use crate::data::continuous::ContinuousDataset;
use crate::data::continuous_params::{continuous_job_spec, takes_parameter, ContinuousJobSpec};
use crate::rl::continuous::ac_bopah::CriticPenaltyBinding;
use crate::rl::continuous::alpha::alpha_at;
use crate::rl::continuous::behaviour_data::MEAN_ACTION_EPISODES;
use crate::rl::continuous::critic_values::CriticValues;
use crate::rl::continuous::features::RbfFeatures;
use crate::rl::continuous::policy::Standardiser;
use crate::rl::continuous::validation_probe::ValidationProbe;
use crate::rl::envs::environment::Environment;
use crate::rl::fold_map::Sequential;
use crate::rl::metrics::summarise;
use crate::training::continuous::{
    checkpoint_evaluations, run_continuous_job_in, Checkpointing, ContinuousCurvePoint, ContinuousReport,
    EvaluationPoint,
};
use crate::vocabulary::Algorithm;

/// Settings.
#[derive(Debug, Clone)]
pub struct ContinuousBench {
    pub task: ContinuousTask,
    pub episodes: usize,
    pub behaviour_steps: usize,
    pub algorithms: Vec<String>,
    /// The seeds run (and summarised): `0..5` for five, `2..4` for a later sitting's share.
    pub seeds: std::ops::Range<u64>,
    pub steps: u64,
    pub eval_interval: u64,
    pub eval_episodes: usize,
    /// Extra job params (JSON object), each given to the runs whose algorithm takes it.
    pub params: Value,
    /// Named variants: an entry of `algorithms` that is a variant's label runs its algorithm
    /// with its params over `params` (the alpha sweep's `alpha-3`: frozen single alpha 3).
    pub variants: Vec<RunVariant>,
    pub jobs: usize,
    pub out: PathBuf,
    /// Train nothing: summarise the runs already kept in `runs/` and list the missing ones
    /// (the state of a protocol that takes several sittings).
    pub kept_only: bool,
}

/// A labelled algorithm with params of its own.
#[derive(Debug, Clone)]
pub struct RunVariant {
    pub label: String,
    pub algorithm: Algorithm,
    pub params: Value,
}

/// KLAC at each fixed alpha, labelled `klac-alpha-A`.
pub fn klac_variants(alphas: &[f64]) -> Vec<RunVariant> {
    alphas
        .iter()
        .map(|&a| RunVariant {
            label: format!("klac-alpha-{a}"),
            algorithm: Algorithm::Klac,
            params: json!({ "alpha": a }),
        })
        .collect()
}

/// One run's outcome.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    pub algorithm: String,
    pub seed: u64,
    pub seconds: f64,
    pub steps_per_second: f64,
    pub evaluations: Vec<EvaluationPoint>,
    pub final_return: Option<f64>,
    pub xi: Option<Vec<f64>>,
    pub hypergradient_steps: usize,
    /// The step of the checkpoint a later sitting resumed this run from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resumed_from: Option<u64>,
    /// The last evaluation under each yardstick, and the last validation-return estimates.
    #[serde(default)]
    pub final_mean_action_return: Option<f64>,
    #[serde(default)]
    pub final_best_of_n_return: Option<f64>,
    #[serde(default)]
    pub final_critic_estimate: Option<f64>,
    #[serde(default)]
    pub final_is_estimate: Option<f64>,
    /// `d rho_valid / d xi` at the final alpha (learned-alpha runs).
    #[serde(default)]
    pub final_hypergradient: Option<Vec<f64>>,
    /// The validation signal read after the last step (learned-alpha runs; runs kept before
    /// it existed have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_validation_probe: Option<ValidationProbe>,
    /// How hard the critics' gradient penalty bound at the last evaluation (KLAC, AC-BOPAH;
    /// runs kept before it existed have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_gradient_penalty: Option<CriticPenaltyBinding>,
    /// The reward critic's values at the data against the returns its rewards allow, at the
    /// last evaluation (KLAC, AC-BOPAH, BCQ, BEAR; runs kept before it existed have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_critic_values: Option<CriticValues>,
    /// The validation curve read at every evaluation (critic and importance-sampling
    /// estimates, mean xi, the gradient penalty's binding, the critic's values against their
    /// bounds), so that a divergence can be dated; runs kept before it was recorded have none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub validation_curve: Vec<ContinuousCurvePoint>,
    /// The matrix-product kernels its sittings ran on ([`crate::rl::continuous::matmul::kernel`]),
    /// in the order they first ran. Runs kept before it was recorded have none: they all ran on
    /// `fma`, the only kernel of the builds before the `avx512` feature.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub matmul_kernels: Vec<String>,
}

/// What the alpha(s) heat map of an AC-BOPAH run needs: xi, the RBF features and the
/// observation standardisation.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct AlphaMap {
    xi: Vec<f64>,
    dim: usize,
    centres: Vec<f64>,
    bandwidth: f64,
    observation_mean: Vec<f32>,
    observation_std: Vec<f32>,
}

impl AlphaMap {
    fn features(&self) -> RbfFeatures {
        RbfFeatures {
            dim: self.dim,
            centres: self.centres.clone(),
            bandwidth: self.bandwidth,
        }
    }

    fn standardiser(&self) -> Standardiser {
        Standardiser {
            mean: self.observation_mean.clone(),
            std: self.observation_std.clone(),
        }
    }

    fn of(report: &ContinuousReport) -> Option<AlphaMap> {
        let alpha = report.alpha.as_ref()?;
        let f = alpha.features.as_ref()?;
        Some(AlphaMap {
            xi: alpha.xi.clone(),
            dim: f.dim,
            centres: f.centres.clone(),
            bandwidth: f.bandwidth,
            observation_mean: report.policy.observations.mean.clone(),
            observation_std: report.policy.observations.std.clone(),
        })
    }
}

/// A finished run as `runs/ALG-seedS.json` keeps it.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunRecord {
    /// The data and job settings it ran with; a record with other settings is run again.
    settings: String,
    /// The sha256 of the behaviour data it trained on (`behaviour.npz`); records kept before
    /// the protocol checked it have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    data_sha256: Option<String>,
    summary: RunSummary,
    alpha_map: Option<AlphaMap>,
}

/// The finished runs of `algorithm` kept in `runs_dir` (`ALG-seedS.json`, any seed, whatever
/// settings they ran with), by seed.
pub fn kept_runs(runs_dir: &Path, algorithm: &str) -> Result<Vec<RunSummary>> {
    let prefix = format!("{algorithm}-seed");
    let mut runs = Vec::new();
    for entry in std::fs::read_dir(runs_dir).with_context(|| format!("reading {}", runs_dir.display()))? {
        let path = entry?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        let seed = name
            .strip_prefix(&prefix)
            .and_then(|rest| rest.strip_suffix(".json"))
            .and_then(|seed| seed.parse::<u64>().ok());
        if seed.is_some() {
            let record: RunRecord = serde_json::from_slice(&std::fs::read(&path)?)
                .with_context(|| format!("reading the run record {}", path.display()))?;
            runs.push(record.summary);
        }
    }
    runs.sort_by_key(|r| r.seed);
    Ok(runs)
}

/// A run a stop signal ended or kept from starting.
#[derive(Debug, thiserror::Error)]
enum Stopped {
    #[error("{0}: stopped at a checkpoint")]
    Checkpointed(String),
    #[error("{0}: not started")]
    NotStarted(String),
}

/// What a stop signal left, for the benchmark's last line: the runs that checkpointed the
/// step they were at, and how many did not start.
fn stop_report(stopped: &[Stopped]) -> String {
    let checkpointed: Vec<&str> = stopped
        .iter()
        .filter_map(|s| match s {
            Stopped::Checkpointed(run) => Some(run.as_str()),
            Stopped::NotStarted(_) => None,
        })
        .collect();
    let not_started = stopped.len() - checkpointed.len();
    let in_flight = match checkpointed.len() {
        0 => "no run was in flight".to_string(),
        1 => format!("{} checkpointed at the step it was at", checkpointed[0]),
        _ => format!("{} checkpointed at the steps they were at", checkpointed.join(", ")),
    };
    format!(
        "stopped by a signal: {in_flight}, {not_started} run{} not started; the same command resumes",
        if not_started == 1 { "" } else { "s" },
    )
}

/// The alpha(s) heat map of one AC-BOPAH run over (theta, theta-dot).
fn alpha_heat_map(map: &AlphaMap, path: &std::path::Path, title: &str) -> Result<()> {
    let (features, standardiser) = (map.features(), map.standardiser());
    let (n_theta, n_dot) = (61, 41);
    let thetas: Vec<f64> = (0..n_theta)
        .map(|i| -std::f64::consts::PI + 2.0 * std::f64::consts::PI * i as f64 / (n_theta - 1) as f64)
        .collect();
    let dots: Vec<f64> = (0..n_dot)
        .map(|j| -8.0 + 16.0 * j as f64 / (n_dot - 1) as f64)
        .collect();
    let values: Vec<Vec<f64>> = dots
        .iter()
        .map(|&d| {
            thetas
                .iter()
                .map(|&t| {
                    let s = standardiser.apply(&[t.cos() as f32, t.sin() as f32, d as f32]);
                    let phi = features.features(&s.iter().map(|&x| f64::from(x)).collect::<Vec<_>>());
                    alpha_at(&map.xi, &phi)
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

pub fn run(cfg: &ContinuousBench) -> Result<Value> {
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("creating {}", cfg.out.display()))?;
    if !cfg.kept_only {
        stop_signal::stop_on_signal();
    }
    let t = Instant::now();
    // The data every run trains on, as `bench pendulum-data`/`mujoco-data` with seed 0 write
    // it: kept from an earlier sitting with these settings, or trained now.
    let settings = behaviour_settings(cfg.task.name(), cfg.behaviour_steps, cfg.episodes);
    let Behaviour {
        data: behaviour,
        sha256: data_sha256,
        kept: behaviour_kept,
    } = kept_or_trained(&cfg.out, &settings, || {
        cfg.task.behaviour(cfg.behaviour_steps, cfg.episodes)
    })?;
    eprintln!(
        "behaviour data {} ({} episodes, sha256 {data_sha256})",
        if behaviour_kept {
            "kept from an earlier sitting"
        } else {
            "trained"
        },
        behaviour.episodes.len()
    );
    let (behaviour_mean, behaviour_std) = (behaviour.return_mean, behaviour.return_std);
    let dataset = ContinuousDataset::from_collected(&behaviour.episodes);
    let data_seconds = t.elapsed().as_secs_f64();
    // The whole protocol this folder holds: this sitting's share merged into the record.
    let mut own_labels = Vec::new();
    for a in &cfg.algorithms {
        let spec = job_spec(cfg, a, dataset.episodes.len())?;
        own_labels.push(LabelSettings {
            label: a.clone(),
            settings: run_settings(cfg, &spec),
        });
    }
    let protocol = ProtocolRecord::merged(
        ProtocolRecord::read(&cfg.out)?,
        ProtocolRecord::new(cfg.seeds.clone(), own_labels),
    );
    protocol.write(&cfg.out)?;
    let seeds = protocol.seeds();
    let algorithms: Vec<String> = protocol.labels.iter().map(|l| l.label.clone()).collect();
    let seed_count = seeds.end.saturating_sub(seeds.start);
    let mut runs: Vec<(String, u64)> = Vec::new();
    for a in &cfg.algorithms {
        for s in cfg.seeds.clone() {
            runs.push((a.clone(), s));
        }
    }
    let runs_dir = cfg.out.join("runs");
    std::fs::create_dir_all(&runs_dir).with_context(|| format!("creating {}", runs_dir.display()))?;
    // Seed by seed: the runs start in the order (seed, algorithm), so a benchmark stopped part
    // way has every algorithm's first seeds rather than all of one algorithm's.
    let mut order: Vec<usize> = (0..runs.len()).collect();
    order.sort_by_key(|&i| (runs[i].1, i));
    let outcomes = in_order(&order, cfg.jobs.max(1), |i| {
        let (algorithm, seed) = (&runs[i].0, &runs[i].1);
        run_or_load(cfg, (&dataset, &data_sha256), &runs_dir, algorithm, *seed)
    });
    let mut outcomes: std::collections::HashMap<(String, u64), Result<Option<RunRecord>>> =
        runs.into_iter().zip(outcomes).collect();
    let mut summaries = Vec::new();
    let mut records = Vec::new();
    let mut missing = Vec::new();
    let mut stopped = Vec::new();
    for l in &protocol.labels {
        for seed in seeds.clone() {
            let (algorithm, seed) = (&l.label, &seed);
            // The rest of the protocol: the kept runs with the recorded settings.
            let o = outcomes
                .remove(&(algorithm.clone(), *seed))
                .unwrap_or_else(|| Ok(kept_record(&runs_dir, algorithm, *seed, (&l.settings, &data_sha256))));
            match o.map_err(|e| e.downcast::<Stopped>()) {
                Ok(Some(r)) => {
                    summaries.push(r.summary.clone());
                    records.push(r);
                }
                Ok(None) => missing.push(format!("{algorithm}-seed{seed}")),
                Err(Ok(stop)) => {
                    missing.push(format!("{algorithm}-seed{seed}"));
                    stopped.push(stop);
                }
                Err(Err(e)) => return Err(e),
            }
        }
    }
    if !stopped.is_empty() {
        anyhow::bail!(stop_report(&stopped));
    }
    if summaries.is_empty() {
        anyhow::bail!("no run is kept in {} for these settings", runs_dir.display());
    }

    // Learning curves: mean ± standard error over seeds at each evaluation step.
    let mut csv = String::from("algorithm,step,mean_return,std_error,seeds\n");
    let mut series = Vec::new();
    let mut table = Vec::new();
    let window = cfg.task.curve_window();
    for a in &algorithms {
        let runs: Vec<&RunSummary> = summaries.iter().filter(|s| &s.algorithm == a).collect();
        let Some(first) = runs.first() else { continue };
        let steps: Vec<u64> = first.evaluations.iter().map(|e| e.step).collect();
        let mut points = Vec::new();
        for (i, step) in steps.iter().enumerate() {
            let values: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.evaluations.get(i))
                .map(|e| e.mean_return)
                .collect();
            let (mean, se) = mean_and_std_error(&values);
            csv.push_str(&format!("{a},{step},{mean},{se},{}\n", values.len()));
            points.push((*step as f64, mean, se));
        }
        if let Some(&(_, mean, se)) = points.last() {
            // Each run's return averaged over all its evaluations (the area under its curve).
            let averages: Vec<f64> = runs
                .iter()
                .map(|r| r.evaluations.iter().map(|e| e.mean_return).sum::<f64>() / r.evaluations.len() as f64)
                .collect();
            let (average, average_se) = mean_and_std_error(&averages);
            let minutes = runs.iter().map(|r| r.seconds).sum::<f64>() / 60.0 / runs.len() as f64;
            table.push(
                json!({"algorithm": a, "seeds": runs.len(), "final_mean_return": mean, "final_std_error": se,
                "average_return_mean": average, "average_return_std_error": average_se, "minutes_per_run": minutes,
                "steps_per_second": runs.iter().map(|r| r.steps_per_second).sum::<f64>() / runs.len() as f64}),
            );
        }
        series.push(Series {
            label: if runs.len() as u64 == seed_count {
                a.clone()
            } else {
                format!("{a} ({} of {seed_count} seeds)", runs.len())
            },
            points: match window {
                1 => points,
                w => moving_average_curve(&runs, &steps, w),
            },
        });
    }
    series.push(Series {
        label: format!("behaviour (SAC {} steps)", cfg.behaviour_steps),
        points: vec![
            (cfg.eval_interval as f64, behaviour_mean, 0.0),
            (cfg.steps as f64, behaviour_mean, 0.0),
        ],
    });
    let (by_mean, by_mean_se) = behaviour.mean_action_return;
    series.push(Series {
        label: "behaviour, mean action".into(),
        points: vec![
            (cfg.eval_interval as f64, by_mean, by_mean_se),
            (cfg.steps as f64, by_mean, by_mean_se),
        ],
    });
    std::fs::write(cfg.out.join("curves.csv"), csv)?;
    // Is alpha lower where the data are dense (Fig. 2)? Per AC-BOPAH seed, over the data's states.
    let alpha_density = alpha_density_by_seed(&records, &dataset);
    std::fs::write(cfg.out.join("alpha_density.md"), alpha_density_markdown(&alpha_density))?;
    // Both yardsticks, with AC-BOPAH minus each algorithm paired by seed.
    let yardsticks = super::yardsticks::tables(&summaries, &algorithms, "ac-bopah");
    std::fs::write(cfg.out.join("yardsticks.md"), super::yardsticks::markdown(&yardsticks))?;
    let run_seconds: f64 = summaries.iter().map(|s| s.seconds).sum();
    let mut summary = summary_table(
        &table,
        behaviour_mean,
        behaviour.mean_action_return,
        seed_count,
        cfg.steps,
    );
    summary.push_str(&format!(
        "\nWall time of the {} kept runs: {:.1} h in all (one thread each).\n",
        summaries.len(),
        run_seconds / 3600.0
    ));
    std::fs::write(cfg.out.join("summary.md"), summary)?;
    let title = format!(
        "{}: true return{} (mean ± s.e. over {})",
        cfg.task.name(),
        match window {
            1 => String::new(),
            w => format!(", moving average of {w} evaluations"),
        },
        if missing.is_empty() {
            seeds_named(&seeds, "")
        } else {
            seeds_named(&seeds, "the kept seeds of ")
        },
    );
    let panel = |title: String, series: Vec<Series>| Panel {
        title,
        x_label: "training steps".into(),
        y_label: "undiscounted return".into(),
        log_x: false,
        y_floor: None,
        legend_below: true,
        series,
    };
    let mut panels = vec![panel(title, series.clone())];
    if window > 1 {
        // The warm-up's low early returns stretch the first panel's y axis; the second fits it
        // to the last two thirds of training, where the algorithms are compared.
        let from = cfg.steps as f64 / 3.0;
        let later = series
            .into_iter()
            .map(|s| Series {
                points: points_from(&s.points, from),
                ..s
            })
            .collect();
        panels.push(panel(format!("the same from step {from:.0}, y axis fitted"), later));
    }
    let cols = panels.len();
    line_panels(&cfg.out.join("learning_curves.svg"), &panels, cols, (720, 480))?;
    if let Some((r, map)) = records
        .iter()
        .filter(|_| cfg.task.is_pendulum())
        .find_map(|r| Some((r, r.alpha_map.as_ref()?)).filter(|(r, _)| r.summary.algorithm == "ac-bopah"))
    {
        alpha_heat_map(
            map,
            &cfg.out.join("alpha_heat_map.svg"),
            &format!("alpha(s) of AC-BOPAH, seed {}", r.summary.seed),
        )?;
    }
    let result = json!({
        "environment": cfg.task.name(),
        "behaviour_steps": cfg.behaviour_steps,
        "episodes": cfg.episodes,
        "behaviour_return_mean": behaviour_mean,
        "behaviour_return_std": behaviour_std,
        "behaviour_mean_action_return_mean": by_mean,
        "behaviour_mean_action_return_std_error": by_mean_se,
        "data_seconds": data_seconds,
        "behaviour_data": "behaviour.npz",
        "behaviour_data_sha256": data_sha256,
        "behaviour_data_kept": behaviour_kept,
        "behaviour_transitions": behaviour.episodes.iter().map(Vec::len).sum::<usize>(),
        "behaviour_training_returns": behaviour.training_returns,
        "steps": cfg.steps,
        "seeds": seed_count,
        "first_seed": seeds.start,
        "params": cfg.params,
        "summary": table,
        "yardsticks": yardsticks,
        "alpha_density": alpha_density,
        "run_seconds_total": run_seconds,
        "runs": summaries,
        "missing_runs": missing,
        "seconds": t.elapsed().as_secs_f64(),
        // The kernel of the sitting that wrote this file; each run names its own.
        "matmul_kernel": crate::rl::continuous::matmul::kernel(),
    });
    std::fs::write(cfg.out.join("results.json"), serde_json::to_string_pretty(&result)?)?;
    Ok(result)
}

/// The part of a polyline from `x = from` on: the points there and after, led by the line's
/// value at `from` (interpolated between its neighbours) where it has no point there.
fn points_from(points: &[(f64, f64, f64)], from: f64) -> Vec<(f64, f64, f64)> {
    let first = points.partition_point(|p| p.0 < from);
    let mut kept = Vec::with_capacity(points.len() - first + 1);
    if let (Some(a), Some(b)) = (first.checked_sub(1).map(|i| points[i]), points.get(first)) {
        if b.0 > from {
            let t = (from - a.0) / (b.0 - a.0);
            kept.push((from, a.1 + t * (b.1 - a.1), a.2 + t * (b.2 - a.2)));
        }
    }
    kept.extend_from_slice(&points[first..]);
    kept
}

/// The learning curve as the paper's Figure 4 draws it: each run's returns averaged over its
/// last `window` evaluations (fewer at the start), then mean ± standard error over the runs at
/// each evaluation step.
fn moving_average_curve(runs: &[&RunSummary], steps: &[u64], window: usize) -> Vec<(f64, f64, f64)> {
    steps
        .iter()
        .enumerate()
        .map(|(i, step)| {
            let values: Vec<f64> = runs
                .iter()
                .filter(|r| r.evaluations.len() > i)
                .map(|r| {
                    let last = &r.evaluations[(i + 1).saturating_sub(window)..=i];
                    last.iter().map(|e| e.mean_return).sum::<f64>() / last.len() as f64
                })
                .collect();
            let (mean, se) = mean_and_std_error(&values);
            (*step as f64, mean, se)
        })
        .collect()
}

/// Mean and standard error of the mean (0 for one value), as the metrics of §7.1 compute them.
/// [`super::alpha_density`] for each kept AC-BOPAH run, and Spearman's rho over the seeds.
fn alpha_density_by_seed(records: &[RunRecord], dataset: &ContinuousDataset) -> Value {
    let runs: Vec<(u64, AlphaDensity)> = records
        .iter()
        .filter(|r| r.summary.algorithm == "ac-bopah")
        .filter_map(|r| Some((r.summary.seed, r.alpha_map.as_ref()?)))
        .map(|(seed, map)| {
            let (features, standardiser) = (map.features(), map.standardiser());
            let states: Vec<f32> = dataset
                .episodes
                .iter()
                .flat_map(|e| &e.steps)
                .flat_map(|s| standardiser.apply(&s.state))
                .collect();
            let alpha = |s: &[f32]| {
                alpha_at(
                    &map.xi,
                    &features.features(&s.iter().map(|&x| f64::from(x)).collect::<Vec<_>>()),
                )
            };
            (seed, alpha_against_density(&states, map.dim, alpha, 2_000, 20_000))
        })
        .collect();
    let rhos: Vec<f64> = runs.iter().map(|(_, d)| d.spearman).collect();
    let (mean, se) = mean_and_std_error(&rhos);
    json!({
        "neighbours": super::alpha_density::NEIGHBOURS,
        "spearman_mean": (!rhos.is_empty()).then_some(mean),
        "spearman_std_error": (!rhos.is_empty()).then_some(se),
        "runs": runs.iter().map(|(seed, d)| json!({"seed": seed, "reading": d})).collect::<Vec<_>>(),
    })
}

fn alpha_density_markdown(v: &Value) -> String {
    let mut md = String::from(
        "# Is alpha lower where the data are dense?\n\nAC-BOPAH's learned alpha(s) at 2,000 of the data's states \
         against the density there (the distance to the 10th nearest of 20,000 data states, standardised \
         observations). Spearman's rho < 0: lower alpha where denser, as the paper's Fig. 2 shows.\n\n\
         | seed | Spearman rho | mean alpha, densest quarter | mean alpha, sparsest quarter |\n| --- | --- | --- | --- |\n",
    );
    for r in v["runs"].as_array().into_iter().flatten() {
        let d = &r["reading"];
        md.push_str(&format!(
            "| {} | {:.3} | {:.3} | {:.3} |\n",
            r["seed"],
            d["spearman"].as_f64().unwrap_or(f64::NAN),
            d["dense_alpha"].as_f64().unwrap_or(f64::NAN),
            d["sparse_alpha"].as_f64().unwrap_or(f64::NAN)
        ));
    }
    if let (Some(m), Some(se)) = (v["spearman_mean"].as_f64(), v["spearman_std_error"].as_f64()) {
        md.push_str(&format!("\nOver the seeds: rho = {m:.3} ± {se:.3} (standard error).\n"));
    } else {
        md.push_str("\nNo AC-BOPAH run is kept yet.\n");
    }
    md
}

fn mean_and_std_error(values: &[f64]) -> (f64, f64) {
    let s = summarise(values);
    (s.mean, s.standard_error)
}

/// The seeds a plot's title names: `5 seeds` for `0..5`, `seeds 2..4` for a later share
/// (`prefix` before either: `the kept seeds of 5`).
fn seeds_named(seeds: &std::ops::Range<u64>, prefix: &str) -> String {
    let n = seeds.end.saturating_sub(seeds.start);
    match (seeds.start, prefix.is_empty()) {
        (0, true) => format!("{n} seeds"),
        (0, false) => format!("{prefix}{n}"),
        (a, _) => format!("{prefix}seeds {a}..{}", seeds.end),
    }
}

/// The summary as a Markdown table (what the README quotes).
/// `behaviour_mean` is the logged episodes' return (sampled actions), `by_mean` the mean and
/// standard error of the behaviour's mean action, the yardstick for evaluations by the mean.
fn summary_table(table: &[Value], behaviour_mean: f64, by_mean: (f64, f64), seeds: u64, steps: u64) -> String {
    let mut md = format!(
        "| algorithm | seeds | return at {steps} steps (mean ± s.e.) | return averaged over the evaluations (mean ± s.e.) | minutes per run |\n| --- | --- | --- | --- | --- |\n| behaviour (the logged episodes, sampled actions) | | {behaviour_mean:.0} | | |\n| behaviour, mean action ({MEAN_ACTION_EPISODES} episodes) | | {:.0} ± {:.0} | | |\n",
        by_mean.0, by_mean.1
    );
    for row in table {
        let f = |k: &str| row[k].as_f64().unwrap_or(f64::NAN);
        // One seed has no standard error.
        let pm = |mean: &str, se: &str| match row["seeds"].as_u64() {
            Some(n) if n > 1 => format!("{:.0} ± {:.0}", f(mean), f(se)),
            _ => format!("{:.0}", f(mean)),
        };
        md.push_str(&format!(
            "| {} | {} of {seeds} | {} | {} | {:.1} |\n",
            row["algorithm"].as_str().unwrap_or(""),
            row["seeds"],
            pm("final_mean_return", "final_std_error"),
            pm("average_return_mean", "average_return_std_error"),
            f("minutes_per_run"),
        ));
    }
    md
}

/// Run `work` on every index of `order`, `jobs` at a time, each thread taking the next index
/// in that order; the results come back indexed as the runs are, not as they started.
fn in_order<T: Send>(order: &[usize], jobs: usize, work: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let done: std::sync::Mutex<Vec<(usize, T)>> = std::sync::Mutex::new(Vec::with_capacity(order.len()));
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(order.len()) {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(&i) = order.get(k) else { break };
                let out = work(i);
                done.lock().unwrap().push((i, out));
            });
        }
    });
    let mut done = done.into_inner().unwrap();
    done.sort_by_key(|(i, _)| *i);
    done.into_iter().map(|(_, t)| t).collect()
}

/// The job one run of `label` trains: the protocol's settings, the paper's settings for the
/// task ([`ContinuousTask::authors_settings`]), then those of `cfg.params` that its algorithm
/// takes, then (for a variant) the variant's own params; each only where the algorithm takes it.
pub fn job_spec(cfg: &ContinuousBench, label: &str, episodes: usize) -> Result<ContinuousJobSpec> {
    let variant = cfg.variants.iter().find(|v| v.label == label);
    let algorithm: Algorithm = match variant {
        Some(v) => v.algorithm,
        None => label.parse().map_err(|e| anyhow::anyhow!("{e}"))?,
    };
    let mut params = json!({
        "steps": cfg.steps,
        "eval_interval": cfg.eval_interval,
        "eval_episodes": cfg.eval_episodes,
        "max_action": cfg.task.max_action(),
    });
    if let (Some(env), Some(p)) = (cfg.task.job_environment(), params.as_object_mut()) {
        p.insert("environment".into(), env.into());
    }
    let own = variant.map(|v| &v.params);
    let authors = cfg.task.authors_settings();
    for extra in [Some(&authors), Some(&cfg.params), own].into_iter().flatten() {
        if let (Some(extra), Some(p)) = (extra.as_object(), params.as_object_mut()) {
            for (k, v) in extra {
                if takes_parameter(algorithm, k) {
                    p.insert(k.clone(), v.clone());
                }
            }
        }
    }
    continuous_job_spec(algorithm, &params, episodes).map_err(|e| anyhow::anyhow!("{label}: {e}"))
}

/// The data and job settings a kept record or checkpoint is matched on: the data's settings
/// and the job's fingerprint (the resolved spec as JSON, stable across code changes that do
/// not change what the spec says).
pub fn run_settings(cfg: &ContinuousBench, spec: &ContinuousJobSpec) -> String {
    let spec = serde_json::to_string(spec).expect("a job spec serialises");
    format!(
        "{} behaviour_steps {} episodes {} | {spec}",
        cfg.task.name(),
        cfg.behaviour_steps,
        cfg.episodes
    )
}

/// Where an unfinished run keeps its last checkpoint, and what it ran with.
pub fn checkpoint_paths(runs_dir: &Path, algorithm: &str, seed: u64) -> (PathBuf, PathBuf) {
    (
        runs_dir.join(format!("{algorithm}-seed{seed}.checkpoint")),
        runs_dir.join(format!("{algorithm}-seed{seed}.checkpoint.json")),
    )
}

/// Beside a run's checkpoint: the settings it belongs to and the training seconds spent
/// up to it (a resumed run's time is the sum over its sittings).
#[derive(Debug, Serialize, Deserialize)]
struct CheckpointNote {
    settings: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    data_sha256: Option<String>,
    step: u64,
    seconds: f64,
    /// The kernels of the sittings so far (`RunSummary::matmul_kernels`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    matmul_kernels: Vec<String>,
}

/// The kernels of a run's sittings: those of the sittings before this one (none for a run
/// that starts now; `fma` for a checkpoint written before they were recorded), then this
/// sitting's if it is another.
fn sittings_kernels(before: Option<&[String]>) -> Vec<String> {
    let mut kernels = match before {
        Some([]) => vec!["fma".to_string()],
        Some(k) => k.to_vec(),
        None => Vec::new(),
    };
    let now = crate::rl::continuous::matmul::kernel();
    if !kernels.iter().any(|k| k == now) {
        kernels.push(now.to_string());
    }
    kernels
}

/// An unfinished run's latest evaluation, for the `--kept-only` log line.
fn describe_evaluation(e: &EvaluationPoint) -> String {
    let yardstick = |name: &str, mean: Option<f64>, se: Option<f64>| {
        mean.map(|m| format!(", {name} {m:.1} ± {:.1}", se.unwrap_or(f64::NAN)))
            .unwrap_or_default()
    };
    format!(
        "; evaluation at step {}{}{}",
        e.step,
        yardstick("mean action", e.mean_action_return, e.mean_action_std_error),
        yardstick("best of 10", e.best_of_n_return, e.best_of_n_std_error)
    )
}

/// `seconds` for a log line: seconds up to two minutes, minutes up to two hours, then hours.
fn wall_time(seconds: f64) -> String {
    if seconds < 120.0 {
        format!("{seconds:.0} s")
    } else if seconds < 7200.0 {
        format!("{:.0} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

/// Write `bytes` whole (the store's temp file, fsync, rename): a killed benchmark leaves no
/// torn file.
fn write_whole(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::store::files::write_atomically(path, bytes).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Whether a kept record or checkpoint `(settings, data checksum)` belongs to this run: the
/// same settings, and the same data where it recorded their checksum.
fn same_run(kept: (&str, Option<&str>), run: (&str, &str)) -> bool {
    kept.0 == run.0 && kept.1.is_none_or(|sha| sha == run.1)
}

/// The kept record of `algorithm`'s `seed` in `runs_dir`, if it has these `(settings, data
/// checksum)`.
fn kept_record(runs_dir: &Path, algorithm: &str, seed: u64, run: (&str, &str)) -> Option<RunRecord> {
    std::fs::read(runs_dir.join(format!("{algorithm}-seed{seed}.json")))
        .ok()
        .and_then(|b| serde_json::from_slice::<RunRecord>(&b).ok())
        .filter(|r| same_run((&r.settings, r.data_sha256.as_deref()), run))
}

/// One run: loaded from `runs_dir` when a record with the same settings is there, or
/// `None` with `kept_only`; trained (and recorded) otherwise, from its last checkpoint
/// when an interrupted sitting left one with the same settings.
fn run_or_load(
    cfg: &ContinuousBench,
    (dataset, data_sha256): (&ContinuousDataset, &str),
    runs_dir: &Path,
    algorithm: &str,
    seed: u64,
) -> Result<Option<RunRecord>> {
    let spec = job_spec(cfg, algorithm, dataset.episodes.len())?;
    let settings = run_settings(cfg, &spec);
    let path = runs_dir.join(format!("{algorithm}-seed{seed}.json"));
    if let Some(kept) = kept_record(runs_dir, algorithm, seed, (&settings, data_sha256)) {
        eprintln!("{algorithm} seed {seed}: kept from {}", path.display());
        return Ok(Some(kept));
    }
    let (checkpoint, note_path) = checkpoint_paths(runs_dir, algorithm, seed);
    let note = std::fs::read(&note_path)
        .ok()
        .and_then(|b| serde_json::from_slice::<CheckpointNote>(&b).ok())
        .filter(|n| same_run((&n.settings, n.data_sha256.as_deref()), (&settings, data_sha256)));
    if cfg.kept_only {
        match &note {
            Some(n) => eprintln!(
                "{algorithm} seed {seed}: unfinished, checkpoint at step {} ({} of training){}",
                n.step,
                wall_time(n.seconds),
                std::fs::read(&checkpoint)
                    .ok()
                    .and_then(|b| checkpoint_evaluations(&b).ok())
                    .and_then(|e| e.last().map(describe_evaluation))
                    .unwrap_or_default()
            ),
            None => eprintln!("{algorithm} seed {seed}: not run yet"),
        }
        return Ok(None);
    }
    if stop_signal::requested() {
        return Err(Stopped::NotStarted(format!("{algorithm} seed {seed}")).into());
    }
    let earlier = note.and_then(|n| Some((std::fs::read(&checkpoint).ok()?, n.seconds, n.matmul_kernels)));
    let seconds_before = earlier.as_ref().map_or(0.0, |(_, s, _)| *s);
    let matmul_kernels = sittings_kernels(earlier.as_ref().map(|(_, _, k)| k.as_slice()));
    eprintln!("{algorithm} seed {seed}: started");
    let started = Instant::now();
    let mut failed_write = None;
    // The run's latest estimate of the time it has left, for the log line at each checkpoint.
    let eta = std::cell::Cell::new(None::<f64>);
    let mut sink = |step: u64, bytes: Vec<u8>| {
        let note = CheckpointNote {
            settings: settings.clone(),
            data_sha256: Some(data_sha256.to_string()),
            step,
            seconds: seconds_before + started.elapsed().as_secs_f64(),
            matmul_kernels: matmul_kernels.clone(),
        };
        let written =
            write_whole(&checkpoint, &bytes).and_then(|()| write_whole(&note_path, &serde_json::to_vec_pretty(&note)?));
        match written {
            Ok(()) => eprintln!(
                "{algorithm} seed {seed}: checkpoint at step {step} of {} ({} of training){}",
                cfg.steps,
                wall_time(note.seconds),
                eta.get()
                    .map(|s| format!(", about {} left", wall_time(s)))
                    .unwrap_or_default()
            ),
            Err(e) => {
                failed_write.get_or_insert(e);
            }
        }
    };
    let mut evaluation = cfg.task.evaluation_environment()?;
    let report = run_continuous_job_in(
        &Sequential,
        evaluation.as_deref_mut().map(|e| e as &mut dyn Environment),
        dataset,
        &spec,
        seed,
        &mut |p| {
            eta.set(p.eta_seconds.or(eta.get()));
            ControlFlow::Continue(())
        },
        Checkpointing {
            resume: earlier.map(|(bytes, _, _)| bytes),
            sink: Some(&mut sink),
            problems: Some(&mut |p| eprintln!("{algorithm} seed {seed}: {p:?}")),
            stop: Some(&stop_signal::requested),
        },
    )
    .map_err(|_| Stopped::Checkpointed(format!("{algorithm} seed {seed}")))?;
    if let Some(e) = failed_write {
        eprintln!("{algorithm} seed {seed}: a checkpoint could not be written: {e:#}");
    }
    let seconds = seconds_before + started.elapsed().as_secs_f64();
    eprintln!(
        "{algorithm} seed {seed}: {seconds:.0} s{}, final return {:?}",
        report
            .resumed_from
            .map(|s| format!(" (resumed from step {s})"))
            .unwrap_or_default(),
        report.evaluations.last().map(|e| e.mean_return)
    );
    let record = RunRecord {
        settings,
        data_sha256: Some(data_sha256.to_string()),
        summary: RunSummary {
            algorithm: algorithm.to_string(),
            seed,
            seconds,
            steps_per_second: cfg.steps as f64 / seconds,
            final_return: report.evaluations.last().map(|e| e.mean_return),
            evaluations: report.evaluations.clone(),
            xi: report.alpha.as_ref().map(|a| a.xi.clone()),
            hypergradient_steps: report.alpha.as_ref().map_or(0, |a| a.hypergradient_steps),
            resumed_from: report.resumed_from,
            final_mean_action_return: report.evaluations.last().and_then(|e| e.mean_action_return),
            final_best_of_n_return: report.evaluations.last().and_then(|e| e.best_of_n_return),
            final_critic_estimate: report.validation_curve.last().and_then(|c| c.critic_estimate),
            final_is_estimate: report.validation_curve.last().and_then(|c| c.is_estimate),
            final_hypergradient: report
                .validation_probe
                .as_ref()
                .and_then(|p| p.trainer_hypergradient())
                .map(<[f64]>::to_vec),
            final_validation_probe: report.validation_probe.clone(),
            final_gradient_penalty: report.validation_curve.last().and_then(|c| c.gradient_penalty),
            final_critic_values: report.validation_curve.last().and_then(|c| c.critic_values),
            validation_curve: report.validation_curve.clone(),
            matmul_kernels,
        },
        alpha_map: AlphaMap::of(&report),
    };
    write_whole(&path, &serde_json::to_vec_pretty(&record)?)?;
    for done in [&checkpoint, &note_path] {
        if let Err(e) = std::fs::remove_file(done) {
            if e.kind() != std::io::ErrorKind::NotFound {
                eprintln!("{algorithm} seed {seed}: could not remove {}: {e}", done.display());
            }
        }
    }
    Ok(Some(record))
}

#[cfg(test)]
mod tests {
    use super::{
        in_order, job_spec, moving_average_curve, points_from, same_run, sittings_kernels, stop_report, wall_time,
        ContinuousBench, EvaluationPoint, RunSummary, Stopped,
    };
    use crate::bench::continuous_task::ContinuousTask;
    use crate::data::continuous_params::{continuous_job_spec, DEFAULT_LIPSCHITZ};
    use crate::rl::envs::pendulum::PendulumVersion;
    use serde_json::{json, Value};

    fn pendulum_bench(params: Value) -> ContinuousBench {
        ContinuousBench {
            task: ContinuousTask::Pendulum(PendulumVersion::V1),
            episodes: 10,
            behaviour_steps: 10,
            algorithms: vec!["ac-bopah".into()],
            seeds: 0..1,
            steps: 100,
            eval_interval: 10,
            eval_episodes: 1,
            params,
            variants: Vec::new(),
            jobs: 1,
            out: "unused".into(),
            kept_only: false,
        }
    }

    #[test]
    fn the_benchmarks_run_at_the_authors_settings_where_the_job_defaults_left_them() {
        let job = continuous_job_spec("ac-bopah".parse().unwrap(), &Value::Null, 10).unwrap();
        assert_eq!((job.lipschitz, DEFAULT_LIPSCHITZ), (300.0, 300.0));
        let bench = job_spec(&pendulum_bench(json!({})), "ac-bopah", 10).unwrap();
        assert_eq!((bench.lipschitz, bench.valid_conservatism), (30.0, 0.0));
        // BC has no penalty: its spec (and so the kept BC runs' fingerprint) is the job's own.
        let protocol = json!({"steps": 100, "eval_interval": 10, "eval_episodes": 1, "max_action": 2.0,
                              "environment": "pendulum-v1"});
        let bc = continuous_job_spec("bc".parse().unwrap(), &protocol, 10).unwrap();
        assert_eq!(
            job_spec(&pendulum_bench(json!({})), "bc", 10).unwrap().fingerprint(0),
            bc.fingerprint(0)
        );
        assert_eq!(bc.lipschitz, 30.0);
        let over = job_spec(
            &pendulum_bench(json!({"lipschitz": 300, "valid_conservatism": 10})),
            "ac-bopah",
            10,
        )
        .unwrap();
        assert_eq!((over.lipschitz, over.valid_conservatism), (300.0, 10.0));
    }

    #[test]
    fn a_stop_names_the_runs_it_checkpointed_and_counts_the_rest() {
        let stopped = [
            Stopped::NotStarted("ac-bopah seed 1".into()),
            Stopped::Checkpointed("bear seed 0".into()),
            Stopped::NotStarted("bcq seed 1".into()),
        ];
        assert_eq!(
            stop_report(&stopped),
            "stopped by a signal: bear seed 0 checkpointed at the step it was at, 2 runs not started; the same command resumes"
        );
        assert_eq!(
            stop_report(&stopped[..1]),
            "stopped by a signal: no run was in flight, 1 run not started; the same command resumes"
        );
    }

    #[test]
    fn wall_times_are_written_in_the_unit_that_reads_best() {
        assert_eq!(wall_time(8.4), "8 s");
        assert_eq!(wall_time(119.0), "119 s");
        assert_eq!(wall_time(120.0), "2 min");
        assert_eq!(wall_time(5430.0), "90 min");
        assert_eq!(wall_time(7200.0), "2.0 h");
        assert_eq!(wall_time(26_640.0), "7.4 h");
    }

    #[test]
    fn a_runs_kernels_are_its_earlier_sittings_then_this_ones() {
        let now = crate::rl::continuous::matmul::kernel().to_string();
        assert_eq!(sittings_kernels(None), vec![now.clone()]);
        // A checkpoint noted before kernels were recorded ran on `fma`.
        let mut old = vec!["fma".to_string()];
        if now != "fma" {
            old.push(now.clone());
        }
        assert_eq!(sittings_kernels(Some(&[])), old);
        let other = vec!["some-other-kernel".to_string()];
        assert_eq!(sittings_kernels(Some(&other)), vec![other[0].clone(), now.clone()]);
        assert_eq!(sittings_kernels(Some(std::slice::from_ref(&now))), vec![now]);
    }

    #[test]
    fn the_moving_average_curve_averages_each_runs_last_evaluations_then_the_runs() {
        let run = |seed, returns: &[f64]| RunSummary {
            algorithm: "bc".into(),
            seed,
            seconds: 1.0,
            steps_per_second: 1.0,
            evaluations: returns
                .iter()
                .enumerate()
                .map(|(i, &r)| EvaluationPoint {
                    step: 10 * (i as u64 + 1),
                    mean_return: r,
                    std_error: 0.0,
                    episodes: 1,
                    mean_action_return: None,
                    mean_action_std_error: None,
                    best_of_n_return: None,
                    best_of_n_std_error: None,
                })
                .collect(),
            final_return: returns.last().copied(),
            xi: None,
            hypergradient_steps: 0,
            resumed_from: None,
            final_mean_action_return: None,
            final_best_of_n_return: None,
            final_critic_estimate: None,
            final_is_estimate: None,
            final_hypergradient: None,
            final_validation_probe: None,
            final_gradient_penalty: None,
            final_critic_values: None,
            validation_curve: Vec::new(),
            matmul_kernels: Vec::new(),
        };
        let (a, b) = (run(0, &[1.0, 2.0, 3.0, 4.0]), run(1, &[3.0, 6.0, 9.0, 12.0]));
        let curve = moving_average_curve(&[&a, &b], &[10, 20, 30, 40], 2);
        // Run a: 1, 1.5, 2.5, 3.5; run b: 3, 4.5, 7.5, 10.5; the mean over the two, and the
        // standard error of two values (half their distance).
        let expected = [(10.0, 2.0, 1.0), (20.0, 3.0, 1.5), (30.0, 5.0, 2.5), (40.0, 7.0, 3.5)];
        for (got, want) in curve.iter().zip(expected) {
            assert!(
                (got.0 - want.0).abs() + (got.1 - want.1).abs() + (got.2 - want.2).abs() < 1e-12,
                "{got:?} against {want:?}"
            );
        }
    }

    #[test]
    fn the_later_panel_starts_each_line_at_its_value_there() {
        // A flat line from 10,000 to 300,000 keeps its level from 100,000 on.
        let flat = [(10_000.0, 415.0, 1.0), (300_000.0, 415.0, 1.0)];
        assert_eq!(
            points_from(&flat, 100_000.0),
            vec![(100_000.0, 415.0, 1.0), (300_000.0, 415.0, 1.0)]
        );
        // A curve with a point there is cut at it, nothing added.
        let curve = [(50.0, 1.0, 0.5), (100.0, 3.0, 1.5), (150.0, 2.0, 1.0)];
        assert_eq!(points_from(&curve, 100.0), curve[1..].to_vec());
        // Between two points: the chord's value, 1 + (75 - 50) / 50 * (3 - 1) = 2.
        assert_eq!(points_from(&curve, 75.0)[0], (75.0, 2.0, 1.0));
        assert_eq!(points_from(&curve, 75.0).len(), 3);
        // Before the first point nothing is added; after the last nothing is left.
        assert_eq!(points_from(&curve, 10.0), curve.to_vec());
        assert!(points_from(&curve, 200.0).is_empty());
    }

    #[test]
    fn a_kept_run_belongs_to_the_same_settings_and_data() {
        assert!(same_run(("s", Some("d")), ("s", "d")));
        assert!(same_run(("s", None), ("s", "d")), "kept before checksums");
        assert!(!same_run(("s", Some("e")), ("s", "d")), "other data");
        assert!(!same_run(("t", Some("d")), ("s", "d")), "other settings");
    }

    #[test]
    fn runs_start_in_the_given_order_and_come_back_indexed() {
        let order = [3, 0, 4, 1, 2];
        let started = std::sync::Mutex::new(Vec::new());
        let out = in_order(&order, 1, |i| {
            started.lock().unwrap().push(i);
            i * 10
        });
        assert_eq!(*started.lock().unwrap(), order);
        assert_eq!(out, vec![0, 10, 20, 30, 40]);
        let mut parallel = in_order(&order, 3, |i| i * 10);
        parallel.sort();
        assert_eq!(
            parallel,
            vec![0, 10, 20, 30, 40],
            "every run exactly once with 3 threads"
        );
    }
}
