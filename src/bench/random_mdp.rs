//! The paper's Figure 3 experiment (§7.1): random MDPs, zeta-optimal behaviour, datasets of
//! several sizes, BOPAH against the baselines, scored by normalised performance in the true MDP.
//!
//! Writes `runs.csv` (one row per seed, zeta, n, algorithm, hyperparameter), `summary.csv` (mean,
//! standard error, 1% and 10% CVaR per cell) and `figure3.svg`/`.png`. Rerunning with the same
//! output folder skips the (seed, zeta, n) blocks already in `runs.csv`.

use std::collections::{BTreeMap, HashSet};
use std::fs::OpenOptions;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::plot::{line_panels, Panel, Series};
use crate::rl::envs::random_mdp::{
    generate, reference_values, sample_trajectories, zeta_optimal_behaviour, Protocol, RandomMdpSpec,
};
use crate::rl::metrics::{normalised_performance, summarise};
use crate::rl::tabular::algorithm::{solve_quietly, TabularAlgorithm};
use crate::rl::tabular::baselines::{RAMDP_KAPPAS, ROBUST_DELTAS, SPIBB_N_WEDGES};
use crate::rl::tabular::evaluation::rho;
use crate::rl::tabular::model::TransitionCounts;
use crate::rl::tabular::{AlphaParameterisation, BopahConfig, Profile};

/// Settings of one experiment.
#[derive(Debug, Clone)]
pub struct RandomMdpBench {
    pub seeds: std::ops::Range<u64>,
    pub zetas: Vec<f64>,
    pub trajectories: Vec<usize>,
    pub protocol: Protocol,
    pub algorithms: Vec<String>,
    pub out: PathBuf,
    pub horizon: usize,
    pub progress: bool,
}

/// One algorithm with one hyperparameter value, as it appears in the CSV.
#[derive(Debug, Clone)]
pub struct Variant {
    pub algorithm: &'static str,
    pub hyperparameter: String,
    pub spec: TabularAlgorithm,
}

/// One variant per value of a baseline's hyperparameter, labelled `key=value`.
fn grid(algorithm: &'static str, key: &str, values: &[f64], spec: impl Fn(f64) -> TabularAlgorithm) -> Vec<Variant> {
    values
        .iter()
        .map(|&v| Variant {
            algorithm,
            hyperparameter: format!("{key}={v}"),
            spec: spec(v),
        })
        .collect()
}

/// Expand algorithm names into their hyperparameter grids.
pub fn variants(names: &[String], states: usize) -> anyhow::Result<Vec<Variant>> {
    let mut out = Vec::new();
    for name in names {
        match name.as_str() {
            "bopah" => {
                for profile in [Profile::Reference, Profile::Paper] {
                    for dof in [1, states] {
                        let pname = if profile == Profile::Reference {
                            "reference"
                        } else {
                            "paper"
                        };
                        out.push(Variant {
                            algorithm: "bopah",
                            hyperparameter: format!("{pname}-D{dof}"),
                            spec: TabularAlgorithm::Bopah {
                                parameterisation: AlphaParameterisation::Tied { states, dof },
                                config: BopahConfig::new(profile),
                            },
                        });
                    }
                }
            }
            "basic-rl" => out.push(Variant {
                algorithm: "basic-rl",
                hyperparameter: "-".into(),
                spec: TabularAlgorithm::BasicRl,
            }),
            "ramdp" => out.extend(grid("ramdp", "kappa", &RAMDP_KAPPAS, |kappa| TabularAlgorithm::Ramdp {
                kappa,
            })),
            "robust-mdp" => out.extend(grid("robust-mdp", "delta", &ROBUST_DELTAS, |delta| {
                TabularAlgorithm::RobustMdp { delta }
            })),
            "spibb" => out.extend(grid("spibb", "n_wedge", &SPIBB_N_WEDGES, |n_wedge| {
                TabularAlgorithm::Spibb { n_wedge }
            })),
            "spibb-leq" => out.extend(grid("spibb-leq", "n_wedge", &SPIBB_N_WEDGES, |n_wedge| {
                TabularAlgorithm::SpibbLeq { n_wedge }
            })),
            other => anyhow::bail!("--algorithms: unknown algorithm '{other}'"),
        }
    }
    Ok(out)
}

/// One row of `runs.csv`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RunRow {
    pub seed: u64,
    pub zeta: f64,
    pub n: usize,
    pub algorithm: String,
    pub hyperparameter: String,
    pub value: f64,
    pub behaviour_value: f64,
    pub optimal_value: f64,
    pub normalised: f64,
    pub seconds: f64,
}

/// `(seed, zeta, n, algorithm, hyperparameter)`: what makes a row unique.
type RowKey = (u64, u64, usize, String, String);

fn zeta_key(z: f64) -> u64 {
    (z * 1e9).round() as u64
}

/// RNG for the MDP of a seed, and for the behaviour and data of a (seed, zeta) pair.
fn rngs(seed: u64, zeta: f64) -> (ChaCha8Rng, ChaCha8Rng) {
    let mdp = ChaCha8Rng::seed_from_u64(seed);
    let mut data = ChaCha8Rng::seed_from_u64(seed);
    data.set_stream(1 + zeta_key(zeta));
    (mdp, data)
}

/// Read finished rows (a torn last line from a killed run is dropped and the file rewritten).
fn read_rows(path: &Path) -> anyhow::Result<Vec<RunRow>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let mut rdr = csv::ReaderBuilder::new().flexible(true).from_path(path)?;
    let mut rows = Vec::new();
    let mut torn = false;
    for r in rdr.deserialize::<RunRow>() {
        match r {
            Ok(row) => rows.push(row),
            Err(_) => torn = true,
        }
    }
    if torn {
        let mut w = csv::Writer::from_path(path)?;
        for r in &rows {
            w.serialize(r)?;
        }
        w.flush()?;
    }
    Ok(rows)
}

/// Run the experiment; returns the number of new rows.
pub fn run(cfg: &RandomMdpBench) -> anyhow::Result<usize> {
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("creating {}", cfg.out.display()))?;
    let spec = RandomMdpSpec {
        protocol: cfg.protocol,
        ..Default::default()
    };
    let variants = variants(&cfg.algorithms, spec.states)?;
    let runs_path = cfg.out.join("runs.csv");
    let existing = read_rows(&runs_path)?;
    let done: HashSet<RowKey> = existing
        .iter()
        .map(|r| {
            (
                r.seed,
                zeta_key(r.zeta),
                r.n,
                r.algorithm.clone(),
                r.hyperparameter.clone(),
            )
        })
        .collect();
    let missing = |seed: u64, zeta: f64, n: usize| -> Vec<&Variant> {
        variants
            .iter()
            .filter(|v| {
                !done.contains(&(
                    seed,
                    zeta_key(zeta),
                    n,
                    v.algorithm.to_string(),
                    v.hyperparameter.clone(),
                ))
            })
            .collect()
    };
    let units: Vec<(u64, f64)> = cfg
        .seeds
        .clone()
        .flat_map(|s| cfg.zetas.iter().map(move |&z| (s, z)))
        .collect();
    let todo: Vec<(u64, f64)> = units
        .into_iter()
        .filter(|&(s, z)| cfg.trajectories.iter().any(|&n| !missing(s, z, n).is_empty()))
        .collect();
    let needs_header = !runs_path.exists() || std::fs::metadata(&runs_path)?.len() == 0;
    let file = OpenOptions::new().create(true).append(true).open(&runs_path)?;
    let writer = Mutex::new(csv::WriterBuilder::new().has_headers(needs_header).from_writer(file));
    let bar = if cfg.progress {
        ProgressBar::new(todo.len() as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} (seed, zeta) [{elapsed_precise} / eta {eta_precise}]")
            .unwrap(),
    );
    let written = std::sync::atomic::AtomicUsize::new(0);
    let max_n = cfg.trajectories.iter().copied().max().unwrap_or(0);
    todo.par_iter().try_for_each(|&(seed, zeta)| -> anyhow::Result<()> {
        let (mut mdp_rng, mut data_rng) = rngs(seed, zeta);
        let env = generate(&spec, &mut mdp_rng);
        let mu = zeta_optimal_behaviour(&env.mdp, zeta, &mut data_rng);
        let (_, _, refs) = reference_values(&env.mdp);
        let behaviour_value = rho(&env.mdp, &mu);
        let all = sample_trajectories(&env, &mu, max_n, cfg.horizon, &mut data_rng);
        for &n in &cfg.trajectories {
            let todo_here = missing(seed, zeta, n);
            if todo_here.is_empty() {
                continue;
            }
            let trajs = &all[..n];
            let reward = match cfg.protocol {
                Protocol::Bopah => env.mdp.reward.clone(),
                Protocol::Spibb => TransitionCounts::from_trajectories(spec.states, spec.actions, trajs).mean_reward(),
            };
            let problem = env.problem(&reward, &mu, trajs);
            let rows: Vec<RunRow> = todo_here
                .iter()
                .map(|v| {
                    let t = Instant::now();
                    let out = solve_quietly(&problem, &v.spec);
                    let seconds = t.elapsed().as_secs_f64();
                    let value = rho(&env.mdp, &out.policy);
                    RunRow {
                        seed,
                        zeta,
                        n,
                        algorithm: v.algorithm.to_string(),
                        hyperparameter: v.hyperparameter.clone(),
                        value,
                        behaviour_value,
                        optimal_value: refs.optimal,
                        normalised: normalised_performance(value, behaviour_value, refs.optimal),
                        seconds,
                    }
                })
                .collect();
            let mut w = writer.lock().unwrap();
            for r in &rows {
                w.serialize(r)?;
            }
            w.flush()?;
            written.fetch_add(rows.len(), std::sync::atomic::Ordering::Relaxed);
        }
        bar.inc(1);
        Ok(())
    })?;
    bar.finish_and_clear();
    drop(writer);
    let rows = read_rows(&runs_path)?;
    let wanted: HashSet<u64> = cfg.zetas.iter().map(|&z| zeta_key(z)).collect();
    let rows: Vec<RunRow> = rows
        .into_iter()
        .filter(|r| {
            cfg.seeds.contains(&r.seed) && wanted.contains(&zeta_key(r.zeta)) && cfg.trajectories.contains(&r.n)
        })
        .collect();
    write_summary(&cfg.out, &rows)?;
    Ok(written.into_inner())
}

/// One cell of `summary.csv`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SummaryRow {
    pub zeta: f64,
    pub n: usize,
    pub algorithm: String,
    pub hyperparameter: String,
    pub runs: usize,
    pub mean: f64,
    pub standard_error: f64,
    pub cvar_1: f64,
    pub cvar_10: f64,
    pub median_seconds: f64,
}

fn write_summary(out: &Path, rows: &[RunRow]) -> anyhow::Result<()> {
    type Cell = (u64, usize, String, String);
    let mut cells: BTreeMap<Cell, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for r in rows {
        let e = cells
            .entry((zeta_key(r.zeta), r.n, r.algorithm.clone(), r.hyperparameter.clone()))
            .or_default();
        e.0.push(r.normalised);
        e.1.push(r.seconds);
    }
    let mut summary = Vec::new();
    for ((z, n, alg, hp), (vals, mut secs)) in cells {
        let s = summarise(&vals);
        secs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        summary.push(SummaryRow {
            zeta: z as f64 / 1e9,
            n,
            algorithm: alg,
            hyperparameter: hp,
            runs: s.count,
            mean: s.mean,
            standard_error: s.standard_error,
            cvar_1: s.cvar_1,
            cvar_10: s.cvar_10,
            median_seconds: secs[secs.len() / 2],
        });
    }
    let mut w = csv::Writer::from_path(out.join("summary.csv"))?;
    for s in &summary {
        w.serialize(s)?;
    }
    w.flush()?;
    figure3(out, &summary)
}

/// Figure 3's layout: one row of panels per zeta (mean, 10%-CVaR, 1%-CVaR against the number of
/// trajectories). Each baseline is drawn with its best hyperparameter by mean over all sizes for
/// that zeta (named in the legend); BOPAH's variants are all drawn.
fn figure3(out: &Path, summary: &[SummaryRow]) -> anyhow::Result<()> {
    let mut zetas: Vec<f64> = summary.iter().map(|s| s.zeta).collect();
    zetas.sort_by(|a, b| b.partial_cmp(a).unwrap());
    zetas.dedup();
    let mut panels = Vec::new();
    for z in zetas {
        let cells: Vec<&SummaryRow> = summary.iter().filter(|s| s.zeta == z).collect();
        let mut by_variant: BTreeMap<(String, String), Vec<&SummaryRow>> = BTreeMap::new();
        for c in &cells {
            by_variant
                .entry((c.algorithm.clone(), c.hyperparameter.clone()))
                .or_default()
                .push(c);
        }
        let mut best: BTreeMap<String, (f64, String)> = BTreeMap::new();
        for ((alg, hp), cs) in &by_variant {
            if alg == "bopah" {
                continue;
            }
            let m = cs.iter().map(|c| c.mean).sum::<f64>() / cs.len() as f64;
            let e = best.entry(alg.clone()).or_insert((f64::NEG_INFINITY, String::new()));
            if m > e.0 {
                *e = (m, hp.clone());
            }
        }
        let chosen: Vec<(String, String)> = by_variant
            .keys()
            .filter(|(alg, hp)| alg == "bopah" || best.get(alg).is_some_and(|b| &b.1 == hp))
            .cloned()
            .collect();
        for (metric, name) in [(0, "mean"), (1, "10%-CVaR"), (2, "1%-CVaR")] {
            let series = chosen
                .iter()
                .map(|key| {
                    let mut pts: Vec<(f64, f64, f64)> = by_variant[key]
                        .iter()
                        .map(|c| {
                            let (y, e) = match metric {
                                0 => (c.mean, c.standard_error),
                                1 => (c.cvar_10, 0.0),
                                _ => (c.cvar_1, 0.0),
                            };
                            (c.n as f64, y, e)
                        })
                        .collect();
                    pts.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
                    let label = if key.1 == "-" {
                        key.0.clone()
                    } else {
                        format!("{} {}", key.0, key.1)
                    };
                    Series { label, points: pts }
                })
                .collect();
            panels.push(Panel {
                title: format!("zeta = {z}: {name} normalised performance (axis cut at -1)"),
                x_label: "number of trajectories".into(),
                y_label: name.into(),
                log_x: true,
                y_floor: Some(-1.0),
                legend_below: false,
                series,
            });
        }
    }
    line_panels(&out.join("figure3.svg"), &panels, 3, (520, 420))
}
