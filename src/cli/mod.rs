//! The command line: `serve`, `keys`, `tabular solve`, `tabular hypergradient`, and `bench ...` (in
//! [`bench`], compiled with the `bench` feature; without it, `bench` says how to get it).

#[cfg_attr(not(feature = "bench"), path = "no_bench.rs")]
mod bench;
mod keys;
mod tenants;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Args, Parser, Subcommand};
use serde_json::json;

use crate::data::params::{tabular_job_spec, DatasetShape};
use crate::data::TabularProblemFile;
use crate::rl::profile::Profile;
use crate::rl::tabular::algorithm::{solve_with, TabularAlgorithm, DEFAULT_DELTA, DEFAULT_KAPPA, DEFAULT_N_WEDGE};
use crate::rl::tabular::bopah::FoldMap;
use crate::rl::tabular::kl_policy_iteration::{Start, POLICY_TOLERANCE};
use crate::rl::tabular::{hypergradient, kl_regularised_policy_iteration, rho, AlphaParameterisation, BehaviourPolicy};
use crate::vocabulary::Algorithm;

#[derive(Parser, Debug)]
#[command(name = "bopah", version, about = "Offline RL with BOPAH (Lee et al., ICML 2020)")]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the HTTP service (see README for the API).
    Serve(crate::config::ServeConfig),
    /// Run jobs only, no API: worker processes beside `serve --workers 0` on a shared
    /// PostgreSQL store (`--database-url`), on as many machines as you like.
    Worker(crate::config::QueueConfig),
    /// API keys for `serve --auth keys`: create, list, revoke.
    #[command(subcommand)]
    Keys(keys::KeysCommand),
    /// Tenants' own quotas, in place of the server's `--tenant-max-*` flags: set, list.
    #[command(subcommand)]
    Tenants(tenants::TenantsCommand),
    /// Tabular (model-based) algorithms on a problem file.
    #[command(subcommand)]
    Tabular(TabularCommand),
    /// Experiments and benchmarks (the paper's figures, speed and load), in binaries built with
    /// the `bench` feature.
    #[cfg_attr(feature = "bench", command(subcommand))]
    Bench(bench::BenchCommand),
}

#[derive(Subcommand, Debug)]
enum TabularCommand {
    /// Learn a policy and print it as JSON.
    Solve(SolveArgs),
    /// Print fold 0's validation value and per-state hypergradient at a given alpha.
    Hypergradient(HypergradientArgs),
}

#[derive(Args, Debug)]
struct ProblemArgs {
    /// Problem file (JSON: S, A, gamma, initial_state, absorbing_state, R, pi_b, optional T).
    #[arg(long)]
    problem: PathBuf,
    /// Dotted key of the trajectories inside the file.
    #[arg(long, default_value = "trajectories")]
    trajectories_key: String,
}

#[derive(Args, Debug)]
struct SolveArgs {
    #[command(flatten)]
    problem: ProblemArgs,
    /// A tabular algorithm: bopah, basic-rl, ramdp, robust-mdp, spibb or spibb-leq.
    #[arg(long)]
    algorithm: Algorithm,
    /// RaMDP penalty (default 0.003).
    #[arg(long)]
    kappa: Option<f64>,
    /// Robust MDP confidence (default 0.1).
    #[arg(long)]
    delta: Option<f64>,
    /// SPIBB count threshold (default 5).
    #[arg(long)]
    n_wedge: Option<f64>,
    /// Number of alpha parameters D (alpha(s) = psi[s mod D]): 1 (global) or S (per state; `S`
    /// or `per-state` also accepted).
    #[arg(long, default_value = "1")]
    dof: String,
    /// reference (the authors' code) or paper.
    #[arg(long, default_value = "reference")]
    profile: Profile,
    /// Number of folds.
    #[arg(long, default_value_t = 2)]
    folds: usize,
    /// Maximum hypergradient steps (default: the profile's).
    #[arg(long)]
    max_iterations: Option<usize>,
    /// Seed (the tabular algorithms are deterministic; recorded for reproducibility).
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Args, Debug)]
struct HypergradientArgs {
    #[command(flatten)]
    problem: ProblemArgs,
    /// alpha per state, comma-separated; one value means every state.
    #[arg(long)]
    alpha: String,
}

/// A command-line error: what went wrong, for stderr.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("{0}")]
    Problem(#[from] crate::data::ProblemError),
    #[error("{field}: {message}")]
    Argument { field: String, message: String },
    #[error(transparent)]
    Other(#[from] anyhow::Error),
}

/// Run an operator command on the store (`keys`, `tenants`) on a runtime of its own.
fn on_store(
    command: impl std::future::Future<Output = Result<Option<serde_json::Value>, CliError>>,
) -> Result<Option<serde_json::Value>, CliError> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(anyhow::Error::from)?
        .block_on(command)
}

fn arg_err(field: &str, message: impl Into<String>) -> CliError {
    CliError::Argument {
        field: field.into(),
        message: message.into(),
    }
}

fn load(args: &ProblemArgs) -> Result<TabularProblemFile, CliError> {
    let text = std::fs::read_to_string(&args.problem)
        .map_err(|e| arg_err("--problem", format!("cannot read {}: {e}", args.problem.display())))?;
    Ok(TabularProblemFile::parse(&text, &args.trajectories_key)?)
}

/// The flags of `tabular solve` as a job's `params` object, validated by the same function the
/// service uses (so a flag and a job parameter mean the same thing).
fn algorithm(args: &SolveArgs, f: &TabularProblemFile) -> Result<TabularAlgorithm, CliError> {
    // JSON has no NaN or infinity: refuse them here rather than let them become null (default).
    for (flag, v) in [
        ("--kappa", args.kappa),
        ("--delta", args.delta),
        ("--n-wedge", args.n_wedge),
    ] {
        if v.is_some_and(|x| !x.is_finite()) {
            return Err(arg_err(flag, "must be a positive finite number"));
        }
    }
    let mut params = serde_json::Map::new();
    let mut put = |key: &str, v: serde_json::Value| {
        params.insert(key.to_string(), v);
    };
    match args.algorithm {
        Algorithm::Bopah => {
            put("profile", json!(args.profile));
            put("folds", json!(args.folds));
            if let Some(m) = args.max_iterations {
                put("max_iterations", json!(m));
            }
            put(
                "dof",
                args.dof.parse::<u64>().map_or_else(|_| json!(args.dof), |d| json!(d)),
            );
        }
        Algorithm::Ramdp => put("kappa", json!(args.kappa.unwrap_or(DEFAULT_KAPPA))),
        Algorithm::RobustMdp => put("delta", json!(args.delta.unwrap_or(DEFAULT_DELTA))),
        Algorithm::Spibb | Algorithm::SpibbLeq => put("n_wedge", json!(args.n_wedge.unwrap_or(DEFAULT_N_WEDGE))),
        _ => {}
    }
    let shape = DatasetShape {
        states: f.states,
        actions: f.actions,
        episodes: f.trajectories.len(),
    };
    tabular_job_spec(args.algorithm, &serde_json::Value::Object(params), shape)
        .map(|spec| spec.algorithm)
        .map_err(|e| arg_err(&format!("--{}", e.field.replace('_', "-")), e.message))
}

/// BOPAH's folds on rayon's pool: a one-off solve may use every core.
struct RayonFolds;

impl FoldMap for RayonFolds {
    fn map<T: Send, R: Send>(&self, items: &mut [T], f: &(dyn Fn(&mut T) -> R + Sync)) -> Vec<R> {
        use rayon::prelude::*;
        items.par_iter_mut().map(f).collect()
    }
}

fn solve(args: &SolveArgs) -> Result<serde_json::Value, CliError> {
    let f = load(&args.problem)?;
    let alg = algorithm(args, &f)?;
    let t = Instant::now();
    let out = solve_with(
        &f.problem(),
        &alg,
        &mut |_| std::ops::ControlFlow::Continue(()),
        &RayonFolds,
    )
    .expect("never canceled");
    let seconds = t.elapsed().as_secs_f64();
    let policy: Vec<&[f64]> = out.policy.chunks(f.actions).collect();
    let value = f.true_mdp.as_ref().map(|m| rho(m, &out.policy));
    Ok(json!({
        "algorithm": alg.name(),
        "policy": policy,
        "value": value,
        "alpha": out.alpha,
        "initial_hypergradient": out.initial_hypergradient,
        "iterations": out.iterations,
        "seconds": seconds,
        "validation_return": out.validation_return,
        "seed": args.seed,
    }))
}

fn hypergradient_cmd(args: &HypergradientArgs) -> Result<serde_json::Value, CliError> {
    let f = load(&args.problem)?;
    let values: Vec<f64> = args
        .alpha
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| arg_err("--alpha", format!("not a list of numbers: {e}")))?;
    if let Some(i) = values.iter().position(|x| !x.is_finite() || *x <= 0.0) {
        return Err(arg_err(
            "--alpha",
            format!("entry {i} must be a positive finite number, got {}", values[i]),
        ));
    }
    let alpha = match values.len() {
        1 => vec![values[0]; f.states],
        n if n == f.states => values,
        n => {
            return Err(arg_err(
                "--alpha",
                format!("expected 1 or S = {} values, got {n}", f.states),
            ))
        }
    };
    if f.trajectories.len() < 2 {
        return Err(arg_err(
            "trajectories",
            "at least two trajectories are needed for a train/valid split",
        ));
    }
    let problem = f.problem();
    let (train, valid) = problem.fold_models(2).swap_remove(0);
    let param = AlphaParameterisation::per_state(f.states);
    let mu = BehaviourPolicy::new(f.behaviour_policy.clone());
    let sol = kl_regularised_policy_iteration(&train, &mu, &alpha, Start::Uniform, POLICY_TOLERANCE);
    let hg = hypergradient(&train, &valid, &mu, &param, &alpha, &sol);
    Ok(json!({ "valid_value": hg.valid_value, "hypergradient": hg.per_state }))
}

fn serve(config: crate::config::ServeConfig) -> Result<Option<serde_json::Value>, CliError> {
    let runtime = logging_runtime(&config.queue.log)?;
    runtime.block_on(async { crate::app::Application::build(config).await?.run_until_signal().await })?;
    Ok(None)
}

fn worker(config: crate::config::QueueConfig) -> Result<Option<serde_json::Value>, CliError> {
    let runtime = logging_runtime(&config.log)?;
    runtime.block_on(crate::app::run_workers(config, crate::app::shutdown_signal()))?;
    Ok(None)
}

/// Install the log filter `log` and build the multi-threaded runtime `serve` and `worker` run on.
fn logging_runtime(log: &str) -> Result<tokio::runtime::Runtime, CliError> {
    let filter =
        tracing_subscriber::EnvFilter::try_new(log).map_err(|e| arg_err("--log", format!("not a log filter: {e}")))?;
    tracing_subscriber::fmt().with_env_filter(filter).init();
    Ok(tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(anyhow::Error::from)?)
}

fn run(cli: Cli) -> Result<Option<serde_json::Value>, CliError> {
    match cli.command {
        Command::Serve(config) => serve(config),
        Command::Worker(config) => worker(config),
        Command::Keys(k) => keys::run(k),
        Command::Tenants(t) => tenants::run(t),
        Command::Tabular(TabularCommand::Solve(a)) => solve(&a).map(Some),
        Command::Tabular(TabularCommand::Hypergradient(a)) => hypergradient_cmd(&a).map(Some),
        Command::Bench(b) => bench::run(b),
    }
}

/// Parse arguments, run, print JSON to stdout or the error to stderr.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(Some(v)) => {
            println!("{v}");
            ExitCode::SUCCESS
        }
        Ok(None) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            // 2 for a usage error (as clap's own), 1 for a failure while running.
            ExitCode::from(if matches!(e, CliError::Argument { .. }) { 2 } else { 1 })
        }
    }
}
