//! `bopah bench klac-step`: the speed of one whole training step (behaviour model, the
//! critics' Q ensembles and V nets with the gradient penalty, actor) of KLAC and of AC-BOPAH
//! (21-output KL critic, valid critic), of one hypergradient per validation trajectory, and of
//! the BCQ and BEAR-QL steps (with their 750-wide VAE), on Pendulum transitions from a
//! uniformly random policy, one thread, subnormals flushed as a job runs. Beside them, the
//! 750-wide VAE's step after `vae_warm_steps` steps of training, on that same trained state
//! with subnormals flushed and not, the timings interleaved; and AC-BOPAH's step and
//! hypergradient on several threads (a job's `threads`).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::jobs::threads::JobThreads;
use crate::rl::continuous::ac_bopah::{AcBopah, AcBopahConfig, AlphaFeatures, Transitions, ValidationTrajectory};
use crate::rl::continuous::alpha::AlphaParameters;
use crate::rl::continuous::bcq::{Bcq, BcqConfig};
use crate::rl::continuous::bear::{Bear, BearConfig};
use crate::rl::continuous::features::RbfFeatures;
use crate::rl::continuous::matmul::{flops, kernel, matmul};
use crate::rl::continuous::q_critics::ConstrainedBaselineConfig;
use crate::rl::continuous::sac::pendulum_observation;
use crate::rl::continuous::subnormals::flush_subnormals;
use crate::rl::continuous::vae::VaeBc;
use crate::rl::envs::pendulum::{Pendulum, PendulumVersion, MAX_TORQUE};

#[derive(Debug, Clone, Serialize)]
pub struct KlacStepReport {
    /// The matrix-product kernel every figure below ran on (`fma`, or `fma+avx512f` with the
    /// `avx512` feature on a CPU that has it).
    pub matmul_kernel: String,
    pub steps: usize,
    pub hidden: usize,
    pub heads: usize,
    pub batch: usize,
    /// Median over repeats.
    /// KLAC (one KL output).
    pub steps_per_second: f64,
    pub milliseconds_per_step: f64,
    /// AC-BOPAH's actor-critic step (21 features, KL critic 458 wide, valid critic).
    pub ac_bopah_steps_per_second: f64,
    pub ac_bopah_milliseconds_per_step: f64,
    /// One hypergradient (eq. 18, 20 actions per state) per 200-step validation trajectory.
    pub hypergradient_seconds_per_trajectory: f64,
    /// BCQ's step (VAE, two Q heads over 10 candidates, perturbation network).
    pub bcq_steps_per_second: f64,
    /// BEAR-QL's step after its warm start (VAE, two Q heads over 10 candidates, actor with
    /// the MMD over 5 + 5 samples, multiplier).
    pub bear_steps_per_second: f64,
    /// The 750-wide VAE (VAE-BC, BCQ, BEAR) after some training, flushed and not.
    pub vae_after_training: VaeStepReport,
    /// Matrix-product arithmetic of one AC-BOPAH step (counted, not estimated), in GFLOP, and
    /// the rate it ran at.
    pub ac_bopah_gflop_per_step: f64,
    pub ac_bopah_gflops: f64,
    /// A plain product of the KL critic's hidden layer (batch 64, 458 x 458) in the layouts a
    /// step uses, timed in the same run: the yardstick for `ac_bopah_gflops`.
    pub sgemm: SgemmReport,
    /// The hypergradient over the validation trajectories with `chi` at every state and at a
    /// draw of a few states per trajectory: cost and variance over repeated draws.
    pub hypergradient_estimators: Vec<EstimatorReport>,
    /// AC-BOPAH's step and hypergradient on 1, 2, ... threads (a job's `threads`), copies of
    /// the same agent timed in turn.
    pub threads: Vec<ThreadsReport>,
}

/// AC-BOPAH on one thread count: medians over the interleaved repeats.
#[derive(Debug, Clone, Serialize)]
pub struct ThreadsReport {
    pub threads: usize,
    pub ac_bopah_steps_per_second: f64,
    pub hypergradient_seconds_per_trajectory: f64,
    /// Against one thread in the same run.
    pub step_speed_up: f64,
    pub hypergradient_speed_up: f64,
}

/// Time `bopah`'s step and hypergradient on each of `counts` threads, the counts interleaved
/// within every repeat.
#[allow(clippy::too_many_arguments)]
fn thread_counts(
    bopah: &AcBopah,
    data: &Transitions,
    valid: &Transitions,
    trajectories: &[ValidationTrajectory],
    counts: &[usize],
    steps: usize,
    repeats: usize,
    seed: u64,
) -> Vec<ThreadsReport> {
    let mut agents: Vec<AcBopah> = counts.iter().map(|_| bopah.clone()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut step_rates, mut hyper_times) = (vec![Vec::new(); counts.len()], vec![Vec::new(); counts.len()]);
    for _ in 0..repeats.max(1) {
        for (i, (&t, agent)) in counts.iter().zip(&mut agents).enumerate() {
            let map = JobThreads::new(t);
            step_rates[i].push(rate(steps, 1, || {
                agent.step_with(&map, data, valid, &[], &mut rng);
            }));
            let start = Instant::now();
            std::hint::black_box(agent.hypergradient_with(&map, trajectories, &mut rng));
            hyper_times[i].push(start.elapsed().as_secs_f64() / trajectories.len() as f64);
        }
    }
    let (steps_1, hyper_1) = (median(step_rates[0].clone()), median(hyper_times[0].clone()));
    counts
        .iter()
        .zip(step_rates.into_iter().zip(hyper_times))
        .map(|(&threads, (rates, times))| {
            let (rate, time) = (median(rates), median(times));
            ThreadsReport {
                threads,
                ac_bopah_steps_per_second: rate,
                hypergradient_seconds_per_trajectory: time,
                step_speed_up: rate / steps_1,
                hypergradient_speed_up: hyper_1 / time,
            }
        })
        .collect()
}

/// One hypergradient estimator's cost and spread.
#[derive(Debug, Clone, Serialize)]
pub struct EstimatorReport {
    /// States per trajectory (`None`: all of them).
    pub states: Option<usize>,
    pub draws: usize,
    /// Median seconds per hypergradient over the trajectories.
    pub seconds: f64,
    /// Variance over draws, summed over the components of `d rho / d xi`.
    pub variance: f64,
    /// `variance x seconds` of the all-states estimator over this one's: how many times more
    /// precision per second of compute (above 1: this one is the better buy).
    pub efficiency_vs_all: f64,
}

/// Each estimator's spread over `draws` draws on the same agent and trajectories.
fn hypergradient_estimators(
    agent: &AcBopah,
    trajectories: &[ValidationTrajectory],
    draws: usize,
    seed: u64,
) -> Vec<EstimatorReport> {
    let mut out: Vec<EstimatorReport> = Vec::new();
    for states in [None, Some(50), Some(20), Some(5)] {
        let mut a = agent.clone();
        a.config.hypergradient.states = states;
        a.config.hypergradient.trajectories = None;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut runs, mut times) = (Vec::new(), Vec::new());
        for _ in 0..draws.max(2) {
            let t = Instant::now();
            runs.push(a.hypergradient(trajectories, &mut rng));
            times.push(t.elapsed().as_secs_f64());
        }
        let d = runs[0].len();
        let variance: f64 = (0..d)
            .map(|k| {
                let mean = runs.iter().map(|r| r[k]).sum::<f64>() / runs.len() as f64;
                runs.iter().map(|r| (r[k] - mean).powi(2)).sum::<f64>() / (runs.len() - 1) as f64
            })
            .sum();
        let seconds = median(times);
        let all = out.first().map_or(variance * seconds, |e| e.variance * e.seconds);
        out.push(EstimatorReport {
            states,
            draws: runs.len(),
            seconds,
            variance,
            efficiency_vs_all: all / (variance * seconds),
        });
    }
    out
}

/// GFLOP/s of one `m x k` by `k x n` product, median of repeats, by layout.
#[derive(Debug, Clone, Serialize)]
pub struct SgemmReport {
    pub m: usize,
    pub k: usize,
    pub n: usize,
    /// `x W` (forward).
    pub forward_gflops: f64,
    /// `x^T delta` (weight gradient).
    pub weight_gradient_gflops: f64,
    /// `delta W^T` (input gradient).
    pub input_gradient_gflops: f64,
}

/// [`SgemmReport`] of the three layouts.
fn sgemm(m: usize, k: usize, n: usize, repeats: usize) -> SgemmReport {
    let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.91).cos()).collect();
    let mut c = vec![0.0f32; m.max(k) * n.max(k)];
    let reps = (2e9 / (2.0 * (m * k * n) as f64)).ceil() as usize;
    let mut time = |f: &mut dyn FnMut(&mut [f32])| {
        let rates: Vec<f64> = (0..repeats.max(1))
            .map(|_| {
                let t = Instant::now();
                for _ in 0..reps {
                    f(&mut c);
                }
                2.0 * (m * k * n * reps) as f64 / t.elapsed().as_secs_f64() / 1e9
            })
            .collect();
        median(rates)
    };
    SgemmReport {
        m,
        k,
        n,
        forward_gflops: time(&mut |c| matmul(c, &a, false, &b, false, m, k, n, false)),
        // (k x m)^T (m x n): the same arithmetic in the weight-gradient layout.
        weight_gradient_gflops: time(&mut |c| matmul(c, &a, true, &b[..m * n], false, k, m, n, false)),
        // (m x n) (k x n)^T.
        input_gradient_gflops: time(&mut |c| matmul(c, &a[..m * n], false, &b, true, m, n, k, false)),
    }
}

/// The 750-wide VAE's step once trained for `warm_steps` (unflushed, as a run before the
/// flush was), timed on copies of that state with subnormals flushed and not.
#[derive(Debug, Clone, Serialize)]
pub struct VaeStepReport {
    pub warm_steps: usize,
    /// Adam moments of the trained state that are subnormal (of all moments).
    pub subnormal_moments: usize,
    pub moments: usize,
    pub unflushed_steps_per_second: f64,
    pub flushed_steps_per_second: f64,
    /// flushed / unflushed, the median of the per-repeat ratios.
    pub speed_up: f64,
}

/// Random-policy Pendulum transitions (`episodes` x 200).
pub fn random_pendulum(episodes: usize, rng: &mut ChaCha8Rng) -> Transitions {
    let mut d = Transitions::new(3, 1);
    for _ in 0..episodes {
        let mut env = Pendulum::reset(PendulumVersion::V1, rng);
        loop {
            let obs = pendulum_observation(&env);
            let a: f32 = rng.gen_range(-0.99..0.99);
            let step = env.step(f64::from(a) * MAX_TORQUE);
            d.push(
                &obs,
                &[a],
                step.reward as f32,
                &pendulum_observation(&env),
                step.terminal,
            );
            if step.timeout {
                break;
            }
        }
    }
    d
}

/// Median steps per second of `step` over `repeats` timings of `steps` steps (after 10 warm-up
/// steps).
fn rate(steps: usize, repeats: usize, mut step: impl FnMut()) -> f64 {
    for _ in 0..10 {
        step();
    }
    let mut rates: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let t = Instant::now();
            for _ in 0..steps {
                step();
            }
            steps as f64 / t.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    rates[rates.len() / 2]
}

/// One timing of `steps` VAE steps on a copy of `vae`, in steps per second.
fn vae_timing(vae: &VaeBc, data: &Transitions, steps: usize, seed: u64) -> f64 {
    let (mut vae, mut rng, mut batch) = (vae.clone(), ChaCha8Rng::seed_from_u64(seed), Transitions::default());
    let t = Instant::now();
    for _ in 0..steps {
        data.sample_into(ConstrainedBaselineConfig::default().batch, &mut rng, &mut batch);
        vae.train_step(&batch.observations, &batch.actions, &mut rng);
    }
    steps as f64 / t.elapsed().as_secs_f64()
}

fn vae_after_training(data: &Transitions, warm_steps: usize, steps: usize, repeats: usize, seed: u64) -> VaeStepReport {
    let c = ConstrainedBaselineConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut vae = VaeBc::new(3, 1, c.vae_hidden, c.learning_rate, &mut rng);
    let mut batch = Transitions::default();
    for _ in 0..warm_steps {
        data.sample_into(c.batch, &mut rng, &mut batch);
        vae.train_step(&batch.observations, &batch.actions, &mut rng);
    }
    let moments: Vec<f32> = [&vae.encoder_opt, &vae.decoder_opt]
        .iter()
        .flat_map(|o| o.m.iter().chain(&o.v).copied())
        .collect();
    let subnormal_moments = moments.iter().filter(|x| x.is_subnormal()).count();
    let (mut unflushed, mut flushed, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for r in 0..repeats.max(1) {
        let u = vae_timing(&vae, data, steps, seed + r as u64);
        let f = {
            let _flushed = flush_subnormals();
            vae_timing(&vae, data, steps, seed + r as u64)
        };
        unflushed.push(u);
        flushed.push(f);
        ratios.push(f / u);
    }
    VaeStepReport {
        warm_steps,
        subnormal_moments,
        moments: moments.len(),
        unflushed_steps_per_second: median(unflushed),
        flushed_steps_per_second: median(flushed),
        speed_up: median(ratios),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(steps: usize, repeats: usize, seed: u64, vae_warm_steps: usize, threads: &[usize]) -> KlacStepReport {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = random_pendulum(50, &mut rng);
    let vae_after_training = vae_after_training(&data, vae_warm_steps, steps.min(200), repeats, seed);
    let _flushed = flush_subnormals();
    let config = AcBopahConfig::default();
    let mut agent = AcBopah::klac(3, 1, 1.0, config.clone(), &mut rng);
    let none = Transitions::default();
    let klac = rate(steps, repeats, || {
        agent.step(&data, &none, &[], &mut rng);
    });
    // AC-BOPAH's inner step: 21 features (20 cover-tree centres + remainder), the 458-wide
    // 21-output KL critic and the valid critic (its own batch); the hypergradient is timed apart.
    let valid = random_pendulum(10, &mut rng);
    let points: Vec<f64> = data.observations.iter().map(|&x| f64::from(x)).collect();
    let features = AlphaFeatures::Rbf(RbfFeatures::fit(&points, 3, 20));
    let alpha = AlphaParameters::Log {
        log_xi: vec![100f64.ln(); features.len()],
        bounds: None,
    };
    let mut bopah = AcBopah::new(3, 1, features, alpha, config.clone(), &mut rng);
    let ac_bopah = rate(steps, repeats, || {
        bopah.step(&data, &valid, &[], &mut rng);
    });
    let before = flops();
    bopah.step(&data, &valid, &[], &mut rng);
    let ac_bopah_gflop_per_step = (flops() - before) as f64 / 1e9;
    let trajectories: Vec<ValidationTrajectory> = valid
        .observations
        .chunks(200 * 3)
        .zip(valid.actions.chunks(200))
        .zip(valid.rewards.chunks(200))
        .map(|((o, a), r)| ValidationTrajectory {
            observations: o.to_vec(),
            actions: a.to_vec(),
            rewards: r.to_vec(),
        })
        .collect();
    let mut times: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(bopah.hypergradient(&trajectories, &mut rng));
            t.elapsed().as_secs_f64() / trajectories.len() as f64
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let mut bcq = Bcq::new(3, 1, BcqConfig::default(), &mut rng);
    let bcq_rate = rate(steps, repeats, || {
        bcq.step(&data, &mut rng);
    });
    let bear_config = BearConfig {
        warm_start: 0,
        ..BearConfig::default()
    };
    let mut bear = Bear::new(3, 1, bear_config, &mut rng);
    let bear_rate = rate(steps, repeats, || {
        bear.step(&data, &mut rng);
    });
    KlacStepReport {
        matmul_kernel: kernel().to_string(),
        steps,
        hidden: config.hidden,
        heads: config.heads,
        batch: config.batch,
        steps_per_second: klac,
        milliseconds_per_step: 1e3 / klac,
        ac_bopah_steps_per_second: ac_bopah,
        ac_bopah_milliseconds_per_step: 1e3 / ac_bopah,
        hypergradient_seconds_per_trajectory: times[times.len() / 2],
        bcq_steps_per_second: bcq_rate,
        bear_steps_per_second: bear_rate,
        vae_after_training,
        ac_bopah_gflop_per_step,
        ac_bopah_gflops: ac_bopah_gflop_per_step * ac_bopah,
        sgemm: sgemm(config.batch, 458, 458, repeats),
        hypergradient_estimators: hypergradient_estimators(&bopah, &trajectories, 8, seed),
        threads: thread_counts(&bopah, &data, &valid, &trajectories, threads, steps, repeats, seed),
    }
}
