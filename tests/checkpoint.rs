//! Checkpoints of continuous jobs: resuming from one gives bit for bit the result of the
//! uninterrupted run, for AC-BOPAH (networks, Adam moments, targets, alpha and its ascent, both
//! RNGs, the curves), for BC, VAE-BC, BCQ and BEAR (across the end of its warm start); a stop
//! (a process shutting down) hands over the checkpoint of the step it came at, or inside a
//! hypergradient of the step before; a checkpoint of another job is ignored; a damaged one is
//! refused without touching the trainer.

use std::ops::ControlFlow;

use bopah::data::continuous::ContinuousDataset;
use bopah::data::continuous_params::{continuous_job_spec, ContinuousJobSpec};
use bopah::rl::continuous::behaviour_data::behaviour_episodes;
use bopah::rl::continuous::checkpoint::{restore, save, CheckpointError};
use bopah::rl::continuous::mlp::Mlp;
use bopah::rl::envs::pendulum::PendulumVersion;
use bopah::training::continuous::{checkpoint_evaluations, run_continuous_job, Checkpointing, ContinuousReport};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

fn dataset() -> ContinuousDataset {
    let episodes = behaviour_episodes(PendulumVersion::V1, 200, 5, 3).episodes;
    ContinuousDataset::from_collected(&episodes)
}

fn params(alg: &str) -> Value {
    let mut p = json!({"steps": 200, "batch_size": 16, "hidden": 12, "heads": 2, "checkpoint_interval": 50,
        "eval_interval": 60, "eval_episodes": 1, "environment": "pendulum-v0"});
    if alg == "ac-bopah" {
        for (k, v) in [
            ("kl_hidden", json!(16)),
            ("h_f", json!(20)),
            ("hypergradient_warmup", json!(40)),
            ("hypergradient_actions", json!(3)),
            ("hypergradient_trajectories", json!(1)),
            ("centres", json!(3)),
        ] {
            p[k] = v;
        }
    }
    if alg == "bcq" || alg == "bear" {
        p["vae_hidden"] = json!(16);
    }
    if alg == "bear" {
        // The resume at step 100 is inside the MMD-only warm start, which ends at 120.
        p["warm_start"] = json!(120);
    }
    p
}

/// Run, keeping every checkpoint.
fn run(
    data: &ContinuousDataset,
    alg: &str,
    seed: u64,
    resume: Option<Vec<u8>>,
) -> (ContinuousReport, Vec<(u64, Vec<u8>)>) {
    let spec = continuous_job_spec(alg.parse().unwrap(), &params(alg), data.episodes.len()).unwrap();
    let mut kept = Vec::new();
    let mut sink = |step: u64, bytes: Vec<u8>| kept.push((step, bytes));
    let report = run_continuous_job(
        data,
        &spec,
        seed,
        &mut |_| ControlFlow::Continue(()),
        Checkpointing {
            resume,
            sink: Some(&mut sink),
            ..Default::default()
        },
    )
    .unwrap();
    (report, kept)
}

fn same(a: &ContinuousReport, b: &ContinuousReport) {
    assert_eq!(a.policy, b.policy, "actor and standardisation");
    assert_eq!(a.alpha, b.alpha, "xi and features");
    assert_eq!(a.validation_curve, b.validation_curve);
    assert_eq!(a.evaluations, b.evaluations);
}

#[test]
fn resuming_from_a_checkpoint_gives_the_uninterrupted_result() {
    let data = dataset();
    for alg in ["ac-bopah", "bc", "vae-bc", "bcq", "bear"] {
        let (whole, kept) = run(&data, alg, 9, None);
        assert_eq!(
            kept.iter().map(|k| k.0).collect::<Vec<_>>(),
            vec![50, 100, 150],
            "{alg}"
        );
        assert_eq!(whole.resumed_from, None);
        // Each checkpoint reports the evaluations made before it (every 60 steps here).
        for (step, bytes) in &kept {
            let so_far: Vec<_> = whole.evaluations.iter().filter(|e| e.step <= *step).cloned().collect();
            assert!(!so_far.is_empty() || *step < 60, "{alg}");
            assert_eq!(checkpoint_evaluations(bytes).unwrap(), so_far, "{alg} at {step}");
        }
        assert!(
            checkpoint_evaluations(&kept[0].1[..100]).is_err(),
            "{alg}: a torn checkpoint"
        );
        let (resumed, _) = run(&data, alg, 9, Some(kept[1].1.clone()));
        assert_eq!(resumed.resumed_from, Some(100), "{alg}");
        same(&whole, &resumed);
        if alg == "ac-bopah" {
            let a = whole.alpha.as_ref().unwrap();
            assert!(
                a.hypergradient_steps > 0 && a.xi.iter().any(|x| *x != 100.0),
                "alpha was trained"
            );
        }
        // A checkpoint of another job (another seed) is ignored: the run starts over.
        let (other, _) = run(&data, alg, 10, Some(kept[1].1.clone()));
        assert_eq!(other.resumed_from, None);
        let (fresh, _) = run(&data, alg, 10, None);
        same(&other, &fresh);
    }
}

/// A stop asked for between checkpoints (a benchmark told to end) writes a checkpoint of the
/// step it came at, and ends the run there; the resume from it is the uninterrupted run.
#[test]
fn a_stop_between_checkpoints_writes_one_of_its_step_and_the_resume_is_uninterrupted() {
    let data = dataset();
    for alg in ["ac-bopah", "bc", "vae-bc", "bcq", "bear"] {
        let (whole, _) = run(&data, alg, 4, None);
        let spec = continuous_job_spec(alg.parse().unwrap(), &params(alg), data.episodes.len()).unwrap();
        let mut kept = Vec::new();
        let mut sink = |step: u64, bytes: Vec<u8>| kept.push((step, bytes));
        let asked = std::cell::Cell::new(0u64);
        // Asked once after each step: yes after step 73, between the checkpoints at 50 and 100
        // (and, for AC-BOPAH, between two hypergradient steps).
        let stop = || {
            asked.set(asked.get() + 1);
            asked.get() >= 73
        };
        let stopped = run_continuous_job(
            &data,
            &spec,
            4,
            &mut |_| ControlFlow::Continue(()),
            Checkpointing {
                sink: Some(&mut sink),
                stop: Some(&stop),
                ..Default::default()
            },
        );
        assert!(stopped.is_err(), "{alg}: the run ended early");
        assert_eq!(asked.get(), 73, "{alg}: asked after each step until the stop");
        assert_eq!(kept.iter().map(|k| k.0).collect::<Vec<_>>(), vec![50, 73], "{alg}");
        let (resumed, _) = run(&data, alg, 4, Some(kept[1].1.clone()));
        assert_eq!(resumed.resumed_from, Some(73), "{alg}");
        same(&whole, &resumed);
    }
}

#[test]
fn a_damaged_or_mismatched_checkpoint_is_refused_and_changes_nothing() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut net = Mlp::new(&[3, 4, 2], &mut rng);
    let bytes = save(&mut net, Default::default()).unwrap();
    let mut other = Mlp::new(&[3, 4, 2], &mut rng);
    let before = other.clone();
    assert!(matches!(
        restore(&mut other, &bytes[..bytes.len() - 4]),
        Err(CheckpointError::Format(_))
    ));
    let mut wider = Mlp::new(&[3, 5, 2], &mut rng);
    let wider_before = wider.clone();
    assert!(matches!(
        restore(&mut wider, &bytes),
        Err(CheckpointError::Shape { .. })
    ));
    assert_eq!(wider, wider_before);
    assert_eq!(other, before);
    restore(&mut other, &bytes).unwrap();
    assert_eq!(other, net);
}

/// An AC-BOPAH job on 100 episodes (20 validation trajectories: two pieces of a
/// hypergradient) with checkpoints every `checkpoint_interval` steps.
fn two_piece_hypergradients(checkpoint_interval: u64) -> (ContinuousDataset, ContinuousJobSpec) {
    let episodes = behaviour_episodes(PendulumVersion::V1, 200, 100, 3).episodes;
    let data = ContinuousDataset::from_collected(&episodes);
    let mut p = params("ac-bopah");
    p["hypergradient_trajectories"] = json!("all");
    p["checkpoint_interval"] = json!(checkpoint_interval);
    let spec = continuous_job_spec("ac-bopah".parse().unwrap(), &p, data.episodes.len()).unwrap();
    (data, spec)
}

/// The run of `spec` with seed 4, never stopped, from `resume` if given.
fn straight(data: &ContinuousDataset, spec: &ContinuousJobSpec, resume: Option<Vec<u8>>) -> ContinuousReport {
    run_continuous_job(
        data,
        spec,
        4,
        &mut |_| ControlFlow::Continue(()),
        Checkpointing {
            resume,
            ..Default::default()
        },
    )
    .unwrap()
}

/// A stop asked for inside a hypergradient (AC-BOPAH's longest piece of work) ends the run
/// there, after the first piece of validation trajectories, with no checkpoint of the
/// half-taken step; resuming from the checkpoint before it gives the uninterrupted result.
#[test]
fn a_stop_inside_a_hypergradient_keeps_no_half_taken_step_and_the_resume_is_uninterrupted() {
    use bopah::rl::continuous::ac_bopah::HYPERGRADIENT_CHUNK;
    let (data, spec) = two_piece_hypergradients(30);
    let mut kept = Vec::new();
    let mut sink = |step: u64, bytes: Vec<u8>| kept.push((step, bytes));
    let mut messages = Vec::new();
    let stopped = run_continuous_job(
        &data,
        &spec,
        4,
        &mut |p| {
            let stop = p.message.contains("hypergradient");
            messages.push((p.step, p.message));
            if stop {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
        Checkpointing {
            sink: Some(&mut sink),
            ..Default::default()
        },
    );
    assert!(stopped.is_err(), "the run stopped");
    // The first hypergradient is due at the warm-up's end, step 40.
    assert_eq!(
        messages.last().unwrap(),
        &(
            40,
            format!("step 40/200: hypergradient, {HYPERGRADIENT_CHUNK} of 20 validation trajectories")
        )
    );
    assert_eq!(kept.iter().map(|k| k.0).collect::<Vec<_>>(), vec![30]);
    let run_with = |resume| straight(&data, &spec, resume);
    let (whole, resumed) = (run_with(None), run_with(Some(kept[0].1.clone())));
    assert_eq!(resumed.resumed_from, Some(30));
    assert!(whole.alpha.as_ref().unwrap().hypergradient_steps > 0);
    same(&whole, &resumed);
}

/// A service's progress callback breaks on shutdown too, so the stop may be first seen there,
/// after the step's own check for it: at a progress report, the run hands over the checkpoint
/// of that step; inside a hypergradient, the one of the step before it (taken before the step
/// began). Either resumes to the uninterrupted result.
#[test]
fn a_stop_first_seen_by_progress_hands_over_the_last_whole_step() {
    let (data, spec) = two_piece_hypergradients(0);
    let run_with = |resume| straight(&data, &spec, resume);
    let whole = run_with(None);
    assert!(whole.alpha.as_ref().unwrap().hypergradient_steps > 1);
    // (where progress breaks, the step whose checkpoint is handed over): a report at step 73
    // (every step reports here, 200 steps), and the first piece of the hypergradient due at
    // step 60 (warm-up 40, every 20 steps).
    type At = fn(u64, &str) -> bool;
    let cases: [(At, u64); 2] = [
        (|step, message| step == 73 && !message.contains("hypergradient"), 73),
        (|step, message| step == 60 && message.contains("hypergradient"), 59),
    ];
    for (breaks_at, handed) in cases {
        let asked = std::cell::Cell::new(false);
        let stop = || asked.get();
        let mut kept = Vec::new();
        let mut sink = |step: u64, bytes: Vec<u8>| kept.push((step, bytes));
        let stopped = run_continuous_job(
            &data,
            &spec,
            4,
            &mut |p| {
                if breaks_at(p.step, &p.message) {
                    asked.set(true);
                }
                if asked.get() {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            },
            Checkpointing {
                sink: Some(&mut sink),
                stop: Some(&stop),
                ..Default::default()
            },
        );
        assert!(stopped.is_err(), "the run stopped");
        assert_eq!(kept.iter().map(|k| k.0).collect::<Vec<_>>(), vec![handed]);
        let resumed = run_with(Some(kept[0].1.clone()));
        assert_eq!(resumed.resumed_from, Some(handed));
        same(&whole, &resumed);
    }
}
