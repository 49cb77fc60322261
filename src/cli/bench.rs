//! `bopah bench ...`: one function per command, each turning its flags into a benchmark's
//! settings and running it (the benchmarks themselves are in [`crate::bench`]).

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, Subcommand};
use serde_json::json;

use super::{arg_err, load, CliError, ProblemArgs};
use crate::bench;
use crate::rl::envs::random_mdp::Protocol;
use crate::vocabulary::Algorithm;

/// A count of at least 1 (clap refuses 0 naming the flag, with exit status 2).
fn positive_u64() -> clap::builder::RangedU64ValueParser<u64> {
    clap::value_parser!(u64).range(1..)
}

/// `--seeds`: `N` (at least 1) for `0..N`, or `A..B` with `A < B` (B exclusive).
fn seed_range(text: &str) -> Result<std::ops::Range<u64>, String> {
    let bad = || format!("expected a count N >= 1 or a range A..B with A < B, got '{text}'");
    let number = |t: &str| t.trim().parse::<u64>().map_err(|_| bad());
    let range = match text.split_once("..") {
        Some((a, b)) => number(a)?..number(b)?,
        None => 0..number(text)?,
    };
    if range.is_empty() {
        return Err(bad());
    }
    Ok(range)
}

/// A finite number of seconds above 0 (refused naming the flag otherwise, negative ones too).
fn positive_seconds(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 => Ok(s),
        _ => Err(format!("'{text}' is not a finite number of seconds above 0")),
    }
}

fn positive_usize() -> clap::builder::RangedU64ValueParser<usize> {
    at_least_usize(1)
}

fn at_least_usize(min: u64) -> clap::builder::RangedU64ValueParser<usize> {
    clap::builder::RangedU64ValueParser::new().range(min..)
}

/// `--params`: extra job params, a JSON object, for runs of `algorithms`. A protocol gives each
/// run the params its algorithm takes, so a key that none of them takes (a misspelling, or a
/// parameter of a newer build) is refused here: it would otherwise be dropped without a word,
/// and the runs would train, and be kept, without it.
fn extra_params(text: &str, algorithms: &[Algorithm]) -> Result<serde_json::Value, CliError> {
    let params: serde_json::Value =
        serde_json::from_str(text).map_err(|e| arg_err("--params", format!("not JSON: {e}")))?;
    let Some(keys) = params.as_object() else {
        return Err(arg_err("--params", "must be a JSON object"));
    };
    let taken = |k: &str| {
        algorithms
            .iter()
            .any(|a| crate::data::continuous_params::takes_parameter(*a, k))
    };
    if let Some(key) = keys.keys().find(|k| !taken(k)) {
        let names: Vec<String> = algorithms.iter().map(|a| a.to_string()).collect();
        return Err(arg_err(
            "--params",
            format!(
                "'{key}' is a parameter of none of this run's algorithms ({})",
                names.join(", ")
            ),
        ));
    }
    Ok(params)
}

/// The algorithms a protocol's `--params` go to: `--algorithms`, and KLAC for `--klac-alphas`.
fn protocol_algorithms(f: &ProtocolArgs) -> Vec<Algorithm> {
    let mut algorithms = f.algorithms.clone();
    if !f.klac_alphas.is_empty() {
        algorithms.push(Algorithm::Klac);
    }
    algorithms
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Figure 3: BOPAH and the baselines on random MDPs.
    RandomMdp(RandomMdpArgs),
    /// Figure 1: validation and true value against alpha.
    AlphaSweep(AlphaSweepArgs),
    /// Median wall time of BOPAH runs on a problem file.
    Speed(SpeedArgs),
    /// Write a large random problem file for the scale benchmark.
    ScaleProblem(ScaleArgs),
    /// HTTP load: upload throughput, and act beside the empty handler (requests/s, p50/p99).
    Load(LoadArgs),
    /// The job queue: claims per second and a trivial job's end-to-end latency with 1, 4 and 16
    /// workers, on SQLite and (given --database-url) PostgreSQL.
    Queue(QueueArgs),
    /// A crash campaign: mixed load, SIGKILLs at random moments, and the ledger of every
    /// acknowledged request checked after each restart (SQLite, or PostgreSQL with workers).
    Chaos(ChaosArgs),
    /// One critic training step (MLP regression + AdamW): fused MLP and plain candle-nn.
    CriticStep(CriticStepArgs),
    /// Pendulum behaviour data: SAC trained online, then episodes of its stochastic policy.
    PendulumData(PendulumDataArgs),
    /// MuJoCo behaviour data (hopper-v4, halfcheetah-v4, walker2d-v4): SAC trained online, then
    /// episodes of its stochastic policy, in the shapes of pendulum-data.
    #[cfg(feature = "mujoco")]
    MujocoData(MujocoDataArgs),
    /// Whole training steps of KLAC, AC-BOPAH (and one hypergradient), BCQ and BEAR: steps per second.
    KlacStep(KlacStepArgs),
    /// Figure 2: AC-BOPAH beside the baselines on Pendulum behaviour data, learning curves and
    /// the alpha(s) heat map.
    Pendulum(PendulumArgs),
    /// Kept runs of several protocol folders side by side (the same behaviour data, other
    /// settings): both yardsticks, a reference minus each paired by seed, each run's returns.
    Compare(CompareArgs),
    /// Figure 4: AC-BOPAH beside the baselines on MuJoCo behaviour data (hopper-v4,
    /// halfcheetah-v4, walker2d-v4), learning curves and paired tables; resumable.
    #[cfg(feature = "mujoco")]
    Mujoco(MujocoArgs),
    /// The continuous Figure 1: true return, validation estimates and hypergradient against a
    /// frozen alpha (single-alpha AC-BOPAH) on Pendulum behaviour data.
    AlphaSweepContinuous(AlphaSweepContinuousArgs),
    /// Issue 12 §1's ablation: AC-BOPAH with every one of the authors' details beside one run
    /// per detail turned off, on Pendulum behaviour data, on a shorter schedule; resumable.
    Ablation(AblationArgs),
}

/// The Pendulum data of the continuous Figure 1 and the ablation: Figure 2's sub-optimal SAC.
#[derive(Args, Debug)]
pub struct SubOptimalPendulumArgs {
    /// pendulum-v1 (gymnasium's) or pendulum-v0 (the paper's gym 0.17).
    #[arg(long, default_value = "pendulum-v1")]
    env: String,
    #[arg(long, default_value_t = 1000, value_parser = at_least_usize(2))]
    episodes: usize,
    /// SAC steps before collecting: 7,000 give a clearly sub-optimal behaviour (about -600).
    #[arg(long, default_value_t = 7_000)]
    behaviour_steps: usize,
}

#[derive(Args, Debug)]
pub struct AblationArgs {
    #[command(flatten)]
    data: SubOptimalPendulumArgs,
    #[arg(long, default_value_t = 3, value_parser = positive_u64())]
    seeds: u64,
    #[arg(long, default_value_t = 20_000, value_parser = positive_u64())]
    steps: u64,
    /// Steps before the first hypergradient step.
    #[arg(long, default_value_t = 10_000)]
    hypergradient_warmup: u64,
    /// `H_f`: steps between hypergradient steps.
    #[arg(long, default_value_t = 50, value_parser = positive_u64())]
    h_f: u64,
    /// Validation trajectories per hypergradient step (the `trajectories-5` variant: 5).
    #[arg(long, default_value_t = 10, value_parser = positive_u64())]
    hypergradient_trajectories: u64,
    #[arg(long, default_value_t = 5_000, value_parser = positive_u64())]
    eval_interval: u64,
    #[arg(long, default_value_t = 30, value_parser = positive_usize())]
    eval_episodes: usize,
    /// Extra job params as a JSON object, given to every run (a variant's own win).
    #[arg(long, default_value = "{}")]
    params: String,
    /// Runs in parallel (one thread each).
    #[arg(long, default_value_t = 1, value_parser = positive_usize())]
    jobs: usize,
    /// Train nothing: summarise the runs already kept in OUT/runs.
    #[arg(long)]
    kept_only: bool,
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args, Debug)]
pub struct AlphaSweepContinuousArgs {
    /// Comma-separated frozen alphas.
    #[arg(long, default_value = "0.3,1,3,10,30,100")]
    alphas: String,
    #[command(flatten)]
    data: SubOptimalPendulumArgs,
    #[arg(long, default_value_t = 3, value_parser = positive_u64())]
    seeds: u64,
    #[arg(long, default_value_t = 100_000, value_parser = positive_u64())]
    steps: u64,
    #[arg(long, default_value_t = 10_000, value_parser = positive_u64())]
    eval_interval: u64,
    #[arg(long, default_value_t = 30, value_parser = positive_usize())]
    eval_episodes: usize,
    /// Extra job params as a JSON object, given to every run.
    #[arg(long, default_value = "{}")]
    params: String,
    /// Runs in parallel (one thread each).
    #[arg(long, default_value_t = 2, value_parser = positive_usize())]
    jobs: usize,
    /// Train nothing: summarise the runs already kept in OUT/runs.
    #[arg(long)]
    kept_only: bool,
    #[arg(long)]
    out: PathBuf,
}

/// The Pendulum behaviour data both Pendulum benches start from.
#[derive(Args, Debug)]
pub struct BehaviourDataArgs {
    /// pendulum-v1 (gymnasium's) or pendulum-v0 (the paper's gym 0.17).
    #[arg(long, default_value = "pendulum-v1")]
    env: String,
    #[arg(long, default_value_t = 1000, value_parser = positive_usize())]
    episodes: usize,
    /// SAC steps before collecting (the behaviour checkpoint; the paper: 10^4; fewer give a
    /// worse behaviour).
    #[arg(long, default_value_t = 10_000)]
    behaviour_steps: usize,
}

/// The flags `bench pendulum` and `bench mujoco` share, with the same defaults.
#[derive(Args, Debug)]
pub struct ProtocolArgs {
    /// Comma-separated continuous algorithms.
    #[arg(
        long,
        default_value = "ac-bopah,ac-bopah-single,klac,bc,vae-bc,bcq,bear",
        value_delimiter = ','
    )]
    algorithms: Vec<Algorithm>,
    /// Comma-separated fixed alphas: one more KLAC per value, labelled `klac-alpha-A`, beside
    /// the plain `klac` at its default (Figure 2's KLAC at 1, 100 and the hindsight best).
    #[arg(long, value_delimiter = ',')]
    klac_alphas: Vec<f64>,
    /// Seeds: `N` for seeds 0 to N-1, or `A..B` for A to B-1 (a share of a protocol that
    /// another process, or a later sitting, runs beside the rest).
    #[arg(long, default_value = "5", value_parser = seed_range)]
    seeds: std::ops::Range<u64>,
    #[arg(long, default_value_t = 10_000, value_parser = positive_u64())]
    eval_interval: u64,
    /// Extra job params as a JSON object (e.g. '{"hypergradient_warmup": 5000}'), given to
    /// each algorithm that takes them (`bench mujoco`: over the protocol's own).
    #[arg(long, default_value = "{}")]
    params: String,
    /// Runs in parallel (one thread each).
    #[arg(long, default_value_t = 2, value_parser = positive_usize())]
    jobs: usize,
    /// Train nothing: summarise the runs already kept in OUT/runs for these settings, and
    /// list the missing ones in results.json.
    #[arg(long)]
    kept_only: bool,
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args, Debug)]
pub struct CompareArgs {
    /// `LABEL=DIR:ALGORITHM`, once per entry: the finished runs of ALGORITHM (a protocol's
    /// label, e.g. klac-alpha-1) kept in DIR/runs, shown as LABEL.
    #[arg(long = "run", required = true, value_parser = clap::value_parser!(bench::compare::Entry))]
    runs: Vec<bench::compare::Entry>,
    /// The label the others are subtracted from, paired by seed.
    #[arg(long)]
    reference: String,
    /// Also write the comparison as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct PendulumArgs {
    #[command(flatten)]
    data: BehaviourDataArgs,
    #[command(flatten)]
    protocol: ProtocolArgs,
    /// Training steps per run (the paper: 10^6).
    #[arg(long, default_value_t = 1_000_000, value_parser = positive_u64())]
    steps: u64,
    #[arg(long, default_value_t = 30, value_parser = positive_usize())]
    eval_episodes: usize,
}

#[derive(Args, Debug)]
pub struct KlacStepArgs {
    /// Steps per timing.
    #[arg(long, default_value_t = 500, value_parser = positive_usize())]
    steps: usize,
    /// Timings (median reported).
    #[arg(long, default_value_t = 5, value_parser = positive_usize())]
    repeats: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Training steps of the 750-wide VAE before its step is timed flushed and not.
    #[arg(long, default_value_t = 3000)]
    vae_warm_steps: usize,
    /// Comma-separated thread counts AC-BOPAH's step and hypergradient are also timed on (the
    /// first is the baseline of the speed-ups).
    #[arg(long, default_value = "1,2", value_delimiter = ',', value_parser = positive_usize())]
    threads: Vec<usize>,
}

#[derive(Args, Debug)]
pub struct PendulumDataArgs {
    #[command(flatten)]
    data: BehaviourDataArgs,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// FILE.jsonl (upload rows) or FILE.npz (D4RL keys).
    #[arg(long)]
    out: PathBuf,
}

/// The MuJoCo behaviour data both MuJoCo benches start from.
#[cfg(feature = "mujoco")]
#[derive(Args, Debug)]
pub struct MujocoBehaviourArgs {
    /// hopper-v4, halfcheetah-v4 or walker2d-v4 (or their -v5).
    #[arg(long)]
    env: String,
    /// Behaviour episodes (`bench mujoco`: 20% held out for AC-BOPAH's validation).
    #[arg(long, default_value_t = 1000, value_parser = positive_usize())]
    episodes: usize,
    /// SAC steps before collecting (the paper: half a million).
    #[arg(long, default_value_t = 500_000, value_parser = positive_usize())]
    behaviour_steps: usize,
    /// Gymnasium's `envs/mujoco/assets` folder (the model files are read from the installed
    /// package; scripts/mujoco.sh sets the variable).
    #[arg(long, env = "BOPAH_MUJOCO_ASSETS")]
    mujoco_assets: PathBuf,
}

#[cfg(feature = "mujoco")]
#[derive(Args, Debug)]
pub struct MujocoDataArgs {
    #[command(flatten)]
    data: MujocoBehaviourArgs,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// FILE.jsonl (upload rows) or FILE.npz (D4RL keys).
    #[arg(long)]
    out: PathBuf,
}

#[cfg(feature = "mujoco")]
#[derive(Args, Debug)]
pub struct MujocoArgs {
    #[command(flatten)]
    data: MujocoBehaviourArgs,
    #[command(flatten)]
    protocol: ProtocolArgs,
    /// Training steps per run.
    #[arg(long, default_value_t = 300_000, value_parser = positive_u64())]
    steps: u64,
    #[arg(long, default_value_t = 10, value_parser = positive_usize())]
    eval_episodes: usize,
}

#[derive(Args, Debug)]
pub struct CriticStepArgs {
    #[arg(long, default_value_t = 23, value_parser = positive_usize())]
    in_dim: usize,
    #[arg(long, default_value_t = 100, value_parser = positive_usize())]
    hidden: usize,
    #[arg(long, default_value_t = 64, value_parser = positive_usize())]
    batch: usize,
    /// Steps per timing.
    #[arg(long, default_value_t = 2000, value_parser = positive_usize())]
    steps: usize,
    /// Timings (median reported).
    #[arg(long, default_value_t = 5, value_parser = positive_usize())]
    repeats: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Args, Debug)]
pub struct LoadArgs {
    /// Rows of the upload file.
    #[arg(long, default_value_t = 1_000_000, value_parser = positive_usize())]
    rows: usize,
    /// Upload repeats (median reported).
    #[arg(long, default_value_t = 3, value_parser = positive_usize())]
    upload_repeats: usize,
    /// Concurrent connections of the closed-loop load.
    #[arg(long, default_value_t = 32, value_parser = positive_usize())]
    connections: usize,
    /// Seconds of load per target and round.
    #[arg(long, allow_negative_numbers = true, value_parser = positive_seconds, default_value_t = 2.0)]
    seconds: f64,
    /// Rounds over the targets (each reports its median round).
    #[arg(long, default_value_t = 5, value_parser = positive_usize())]
    rounds: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Args, Debug)]
pub struct ChaosArgs {
    /// SIGKILLs (0: run the load for --seconds without kills).
    #[arg(long, default_value_t = 100)]
    kills: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Concurrent clients of the mixed load.
    #[arg(long, default_value_t = 4, value_parser = positive_usize())]
    clients: usize,
    /// With --kills 0: seconds of load.
    #[arg(long, allow_negative_numbers = true, value_parser = positive_seconds, default_value_t = 600.0)]
    seconds: f64,
    /// A PostgreSQL server (its role may CREATE DATABASE): the campaign runs an API server and
    /// two workers on a scratch database there. Without it, one server on SQLite.
    #[arg(long, env = "BOPAH_DATABASE_URL")]
    database_url: Option<String>,
    /// Also write the report here.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct QueueArgs {
    #[arg(long, default_value = "1,4,16", value_delimiter = ',', value_parser = positive_usize())]
    workers: Vec<usize>,
    /// Jobs claimed per claims round.
    #[arg(long, default_value_t = 2000, value_parser = positive_usize())]
    jobs: usize,
    /// Jobs timed end to end per latency round.
    #[arg(long, default_value_t = 30, value_parser = positive_usize())]
    latency_jobs: usize,
    #[arg(long, default_value_t = 3, value_parser = positive_usize())]
    rounds: usize,
    /// A PostgreSQL server (its role may CREATE DATABASE: a scratch database is made and
    /// dropped per measurement); without it, SQLite only.
    #[arg(long, env = "BOPAH_DATABASE_URL")]
    database_url: Option<String>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Args, Debug)]
pub struct RandomMdpArgs {
    /// Seed range `A..B` (B exclusive), or a count `N` for `0..N`.
    #[arg(long, default_value = "0..100", value_parser = seed_range)]
    seeds: std::ops::Range<u64>,
    #[arg(long, default_value = "0.9,0.5", value_delimiter = ',')]
    zeta: Vec<f64>,
    #[arg(long, default_value = "10,20,50,100,200,500,1000,2000", value_delimiter = ',')]
    trajectories: Vec<usize>,
    #[arg(long, default_value = "bopah")]
    protocol: String,
    #[arg(
        long,
        default_value = "bopah,basic-rl,ramdp,robust-mdp,spibb,spibb-leq",
        value_delimiter = ','
    )]
    algorithms: Vec<String>,
    #[arg(long)]
    out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Hide the progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Args, Debug)]
pub struct AlphaSweepArgs {
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    out: PathBuf,
    /// Trials averaged (the paper uses 300).
    #[arg(long, default_value_t = 300, value_parser = positive_usize())]
    trials: usize,
}

#[derive(Args, Debug)]
pub struct SpeedArgs {
    #[command(flatten)]
    problem: ProblemArgs,
    #[arg(long, default_value_t = 5, value_parser = positive_usize())]
    repeats: usize,
}

#[derive(Args, Debug)]
pub struct ScaleArgs {
    #[arg(long, default_value_t = 10_000)]
    states: usize,
    #[arg(long, default_value_t = 10)]
    actions: usize,
    #[arg(long, default_value_t = 1_000_000)]
    transitions: usize,
    #[arg(long, default_value_t = 100)]
    horizon: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    out: PathBuf,
}

/// `bopah bench random-mdp`.
fn bench_random_mdp(a: RandomMdpArgs) -> Result<Option<serde_json::Value>, CliError> {
    let protocol: Protocol = a.protocol.parse().map_err(|e: String| arg_err("--protocol", e))?;
    if let Some(z) = a.zeta.iter().find(|z| !(0.0..=1.0).contains(*z)) {
        return Err(arg_err("--zeta", format!("must be in [0, 1], got {z}")));
    }
    if a.trajectories.contains(&0) {
        return Err(arg_err("--trajectories", "sizes must be positive"));
    }
    let cfg = bench::random_mdp::RandomMdpBench {
        seeds: a.seeds,
        zetas: a.zeta,
        trajectories: a.trajectories,
        protocol,
        algorithms: a.algorithms,
        out: a.out,
        horizon: 50,
        progress: !a.quiet,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()
        .map_err(anyhow::Error::from)?;
    let t = Instant::now();
    let rows = pool.install(|| bench::random_mdp::run(&cfg))?;
    Ok(Some(
        json!({ "new_rows": rows, "seconds": t.elapsed().as_secs_f64(), "out": cfg.out }),
    ))
}

/// `bopah bench alpha-sweep`.
fn bench_alpha_sweep(a: AlphaSweepArgs) -> Result<Option<serde_json::Value>, CliError> {
    let cfg = bench::alpha_sweep::AlphaSweep {
        seed: a.seed,
        trials: a.trials,
        out: a.out,
        grid_1d: 41,
        grid_2d: 21,
    };
    bench::alpha_sweep::run(&cfg)?;
    Ok(None)
}

/// `bopah bench speed`.
fn bench_speed(a: SpeedArgs) -> Result<Option<serde_json::Value>, CliError> {
    let f = load(&a.problem)?;
    let timings = bench::speed::bopah_timings(&f, a.repeats);
    Ok(Some(
        json!({ "states": f.states, "trajectories": f.trajectories.len(), "timings": timings }),
    ))
}

/// `bopah bench klac-step`.
fn bench_klac_step(a: KlacStepArgs) -> Result<Option<serde_json::Value>, CliError> {
    let r = bench::klac_step::run(a.steps, a.repeats, a.seed, a.vae_warm_steps, &a.threads);
    Ok(Some(serde_json::to_value(r).map_err(anyhow::Error::from)?))
}

/// The lengths of a protocol, which `bench pendulum` and `bench mujoco` default differently.
struct Lengths {
    episodes: usize,
    behaviour_steps: usize,
    steps: u64,
    eval_episodes: usize,
}

/// Check every run's job before hours of training start, then run the protocol in `task`
/// with the job params `params`.
fn run_protocol(
    task: bench::continuous_task::ContinuousTask,
    n: Lengths,
    f: ProtocolArgs,
    params: serde_json::Value,
) -> Result<Option<serde_json::Value>, CliError> {
    if n.episodes < 2 {
        return Err(arg_err(
            "--episodes",
            "must be at least 2 (some are held out for validation)",
        ));
    }
    for alg in &f.algorithms {
        let own: serde_json::Map<String, serde_json::Value> = params
            .as_object()
            .into_iter()
            .flatten()
            .filter(|(k, _)| crate::data::continuous_params::takes_parameter(*alg, k))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        crate::data::continuous_params::continuous_job_spec(*alg, &serde_json::Value::Object(own), n.episodes)
            .map_err(|e| arg_err("--algorithms", e.to_string()))?;
    }
    if let Some(bad) = f.klac_alphas.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
        return Err(arg_err("--klac-alphas", format!("{bad} is not a positive number")));
    }
    let variants = bench::continuous_protocol::klac_variants(&f.klac_alphas);
    let mut algorithms: Vec<String> = f.algorithms.iter().map(|x| x.to_string()).collect();
    algorithms.extend(variants.iter().map(|v| v.label.clone()));
    let cfg = bench::continuous_protocol::ContinuousBench {
        task,
        episodes: n.episodes,
        behaviour_steps: n.behaviour_steps,
        algorithms,
        seeds: f.seeds,
        steps: n.steps,
        eval_interval: f.eval_interval,
        eval_episodes: n.eval_episodes,
        params,
        variants,
        jobs: f.jobs,
        out: f.out,
        kept_only: f.kept_only,
    };
    let r = bench::continuous_protocol::run(&cfg)?;
    Ok(Some(r))
}

/// `bopah bench pendulum`.
fn bench_pendulum(a: PendulumArgs) -> Result<Option<serde_json::Value>, CliError> {
    let version = a.data.env.parse().map_err(|e: String| arg_err("--env", e))?;
    let params = extra_params(&a.protocol.params, &protocol_algorithms(&a.protocol))?;
    let lengths = Lengths {
        episodes: a.data.episodes,
        behaviour_steps: a.data.behaviour_steps,
        steps: a.steps,
        eval_episodes: a.eval_episodes,
    };
    let task = bench::continuous_task::ContinuousTask::Pendulum(version);
    run_protocol(task, lengths, a.protocol, params)
}

/// `bopah bench mujoco`: the protocol's own settings for the task (KLAC at alpha 1; the
/// authors' gradient penalty, `ContinuousTask::authors_settings`), under the flags' `--params`.
#[cfg(feature = "mujoco")]
fn bench_mujoco(a: MujocoArgs) -> Result<Option<serde_json::Value>, CliError> {
    use crate::rl::envs::mujoco::MujocoTask;
    let task: MujocoTask = a.data.env.parse().map_err(|e: String| arg_err("--env", e))?;
    check_mujoco_assets(task, &a.data.mujoco_assets)?;
    let mut params = json!({"alpha": 1.0});
    for (k, v) in extra_params(&a.protocol.params, &protocol_algorithms(&a.protocol))?
        .as_object()
        .into_iter()
        .flatten()
    {
        params[k] = v.clone();
    }
    let lengths = Lengths {
        episodes: a.data.episodes,
        behaviour_steps: a.data.behaviour_steps,
        steps: a.steps,
        eval_episodes: a.eval_episodes,
    };
    let task = bench::continuous_task::ContinuousTask::Mujoco {
        task,
        assets: a.data.mujoco_assets,
    };
    run_protocol(task, lengths, a.protocol, params)
}

/// `--mujoco-assets` must hold the task's model file.
#[cfg(feature = "mujoco")]
fn check_mujoco_assets(task: crate::rl::envs::mujoco::MujocoTask, assets: &std::path::Path) -> Result<(), CliError> {
    let model_file = task.rules().model_file;
    if !assets.join(model_file).is_file() {
        return Err(arg_err(
            "--mujoco-assets",
            format!(
                "{} has no {model_file}: give gymnasium's envs/mujoco/assets folder",
                assets.display()
            ),
        ));
    }
    Ok(())
}

/// `bopah bench alpha-sweep-continuous`.
fn bench_alpha_sweep_continuous(a: AlphaSweepContinuousArgs) -> Result<Option<serde_json::Value>, CliError> {
    let version = a.data.env.parse().map_err(|e: String| arg_err("--env", e))?;
    let params = extra_params(&a.params, &[Algorithm::AcBopahSingle])?;
    let alphas: Vec<f64> = a
        .alphas
        .split(',')
        .map(|s| s.trim().parse::<f64>().ok().filter(|x| x.is_finite() && *x > 0.0))
        .collect::<Option<_>>()
        .ok_or_else(|| arg_err("--alphas", "expected comma-separated positive numbers"))?;
    let protocol = bench::continuous_protocol::ContinuousBench {
        task: bench::continuous_task::ContinuousTask::Pendulum(version),
        episodes: a.data.episodes,
        behaviour_steps: a.data.behaviour_steps,
        algorithms: Vec::new(),
        seeds: 0..a.seeds,
        steps: a.steps,
        eval_interval: a.eval_interval,
        eval_episodes: a.eval_episodes,
        params,
        variants: Vec::new(),
        jobs: a.jobs,
        out: a.out,
        kept_only: a.kept_only,
    };
    // Every variant's job must be valid before hours of training start.
    let probe = bench::continuous_protocol::ContinuousBench {
        variants: bench::alpha_sweep_continuous::variants(&alphas, a.steps),
        ..protocol.clone()
    };
    for alpha in &alphas {
        bench::continuous_protocol::job_spec(&probe, &bench::alpha_sweep_continuous::label(*alpha), a.data.episodes)
            .map_err(|e| arg_err("--params", e.to_string()))?;
    }
    Ok(Some(bench::alpha_sweep_continuous::run(&protocol, &alphas)?))
}

/// `bopah bench compare`: the markdown on stdout.
fn bench_compare(a: CompareArgs) -> Result<Option<serde_json::Value>, CliError> {
    let comparison = bench::compare::compare(&a.runs, &a.reference).map_err(|e| match e.flag() {
        Some(flag) => arg_err(flag, e.to_string()),
        None => CliError::Other(anyhow::Error::from(e)),
    })?;
    print!("{}", bench::compare::markdown(&comparison));
    if let Some(out) = a.out {
        std::fs::write(
            &out,
            serde_json::to_vec_pretty(&comparison).map_err(anyhow::Error::from)?,
        )
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", out.display()))?;
    }
    Ok(None)
}

/// `bopah bench ablation`.
fn bench_ablation(a: AblationArgs) -> Result<Option<serde_json::Value>, CliError> {
    let version = a.data.env.parse().map_err(|e: String| arg_err("--env", e))?;
    let mut params = json!({
        "hypergradient_warmup": a.hypergradient_warmup,
        "h_f": a.h_f,
        "hypergradient_trajectories": a.hypergradient_trajectories,
    });
    if let (Some(p), Some(extra)) = (
        params.as_object_mut(),
        extra_params(&a.params, &[Algorithm::AcBopah])?.as_object(),
    ) {
        p.extend(extra.clone());
    }
    let protocol = bench::continuous_protocol::ContinuousBench {
        task: bench::continuous_task::ContinuousTask::Pendulum(version),
        episodes: a.data.episodes,
        behaviour_steps: a.data.behaviour_steps,
        algorithms: bench::ablation::labels(),
        seeds: 0..a.seeds,
        steps: a.steps,
        eval_interval: a.eval_interval,
        eval_episodes: a.eval_episodes,
        params,
        variants: bench::ablation::variants(),
        jobs: a.jobs,
        out: a.out,
        kept_only: a.kept_only,
    };
    // Every variant's job must be valid before hours of training start.
    for label in &protocol.algorithms {
        bench::continuous_protocol::job_spec(&protocol, label, a.data.episodes)
            .map_err(|e| arg_err("--params", e.to_string()))?;
    }
    Ok(Some(bench::ablation::run(&protocol)?))
}

/// `--out` of the data commands: a `.jsonl` or `.npz` file.
fn data_file(out: &std::path::Path) -> Result<(), CliError> {
    match out.extension().and_then(|e| e.to_str()) {
        Some("jsonl" | "npz") => Ok(()),
        _ => Err(arg_err("--out", "must end in .jsonl or .npz")),
    }
}

/// The runtime of the benchmarks that run a server and its clients.
fn multi_thread_runtime() -> Result<tokio::runtime::Runtime, CliError> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(anyhow::Error::from)?)
}

/// `bopah bench pendulum-data`.
fn bench_pendulum_data(a: PendulumDataArgs) -> Result<Option<serde_json::Value>, CliError> {
    let version = a.data.env.parse().map_err(|e: String| arg_err("--env", e))?;
    data_file(&a.out)?;
    let cfg = bench::pendulum_data::PendulumData {
        version,
        episodes: a.data.episodes,
        behaviour_steps: a.data.behaviour_steps,
        seed: a.seed,
        out: a.out,
    };
    let r = bench::pendulum_data::run(&cfg)?;
    Ok(Some(serde_json::to_value(r).map_err(anyhow::Error::from)?))
}

/// `bopah bench mujoco-data`.
#[cfg(feature = "mujoco")]
fn bench_mujoco_data(a: MujocoDataArgs) -> Result<Option<serde_json::Value>, CliError> {
    let task: crate::rl::envs::mujoco::MujocoTask = a.data.env.parse().map_err(|e: String| arg_err("--env", e))?;
    data_file(&a.out)?;
    check_mujoco_assets(task, &a.data.mujoco_assets)?;
    let cfg = bench::mujoco_data::MujocoData {
        task,
        assets: a.data.mujoco_assets,
        episodes: a.data.episodes,
        behaviour_steps: a.data.behaviour_steps,
        seed: a.seed,
        out: a.out,
    };
    let r = bench::mujoco_data::run(&cfg)?;
    Ok(Some(serde_json::to_value(r).map_err(anyhow::Error::from)?))
}

/// `bopah bench critic-step`.
fn bench_critic_step(a: CriticStepArgs) -> Result<Option<serde_json::Value>, CliError> {
    let r = bench::critic_step::run(a.in_dim, a.hidden, a.batch, a.steps, a.repeats, a.seed)?;
    Ok(Some(serde_json::to_value(r).map_err(anyhow::Error::from)?))
}

/// `bopah bench load`.
fn bench_load(a: LoadArgs) -> Result<Option<serde_json::Value>, CliError> {
    let cfg = bench::load::LoadBench {
        rows: a.rows,
        upload_repeats: a.upload_repeats,
        connections: a.connections,
        seconds: a.seconds,
        rounds: a.rounds,
        seed: a.seed,
    };
    let runtime = multi_thread_runtime()?;
    let report = runtime.block_on(bench::load::run(&cfg))?;
    Ok(Some(serde_json::to_value(report).map_err(anyhow::Error::from)?))
}

/// `bopah bench chaos`.
fn bench_chaos(a: ChaosArgs) -> Result<Option<serde_json::Value>, CliError> {
    if let Some(url) = &a.database_url {
        crate::store::Database::from_url(Some(url)).map_err(|e| arg_err("--database-url", e.to_string()))?;
    }
    let cfg = bench::chaos::ChaosBench {
        kills: a.kills,
        seed: a.seed,
        clients: a.clients,
        seconds: a.seconds,
        database_url: a.database_url,
    };
    let runtime = multi_thread_runtime()?;
    let report = runtime.block_on(bench::chaos::run(&cfg))?;
    let value = serde_json::to_value(report).map_err(anyhow::Error::from)?;
    if let Some(out) = &a.out {
        std::fs::write(
            out,
            serde_json::to_string_pretty(&value).map_err(anyhow::Error::from)? + "\n",
        )
        .map_err(|e| arg_err("--out", e.to_string()))?;
    }
    Ok(Some(value))
}

/// `bopah bench queue`.
fn bench_queue(a: QueueArgs) -> Result<Option<serde_json::Value>, CliError> {
    if let Some(url) = &a.database_url {
        crate::store::Database::from_url(Some(url)).map_err(|e| arg_err("--database-url", e.to_string()))?;
    }
    let cfg = bench::queue::QueueBench {
        workers: a.workers,
        jobs: a.jobs,
        latency_jobs: a.latency_jobs,
        rounds: a.rounds,
        database_url: a.database_url,
        seed: a.seed,
    };
    let runtime = multi_thread_runtime()?;
    let report = runtime.block_on(bench::queue::run(&cfg))?;
    Ok(Some(serde_json::to_value(report).map_err(anyhow::Error::from)?))
}

/// `bopah bench scale-problem`.
fn bench_scale_problem(a: ScaleArgs) -> Result<Option<serde_json::Value>, CliError> {
    if a.states < 2 || a.actions < 1 || a.transitions < 1 || a.horizon < 1 {
        return Err(arg_err(
            "--states",
            "need states >= 2, actions, transitions and horizon >= 1",
        ));
    }
    bench::speed::write_scale_problem(&a.out, a.states, a.actions, a.transitions, a.horizon, a.seed)?;
    Ok(None)
}

/// Run one `bench` command.
pub fn run(command: BenchCommand) -> Result<Option<serde_json::Value>, CliError> {
    match command {
        BenchCommand::RandomMdp(a) => bench_random_mdp(a),
        BenchCommand::AlphaSweep(a) => bench_alpha_sweep(a),
        BenchCommand::Speed(a) => bench_speed(a),
        BenchCommand::KlacStep(a) => bench_klac_step(a),
        BenchCommand::Pendulum(a) => bench_pendulum(a),
        BenchCommand::Compare(a) => bench_compare(a),
        BenchCommand::AlphaSweepContinuous(a) => bench_alpha_sweep_continuous(a),
        BenchCommand::Ablation(a) => bench_ablation(a),
        BenchCommand::PendulumData(a) => bench_pendulum_data(a),
        BenchCommand::CriticStep(a) => bench_critic_step(a),
        BenchCommand::Load(a) => bench_load(a),
        BenchCommand::Queue(a) => bench_queue(a),
        BenchCommand::Chaos(a) => bench_chaos(a),
        #[cfg(feature = "mujoco")]
        BenchCommand::MujocoData(a) => bench_mujoco_data(a),
        #[cfg(feature = "mujoco")]
        BenchCommand::Mujoco(a) => bench_mujoco(a),
        BenchCommand::ScaleProblem(a) => bench_scale_problem(a),
    }
}
