//! A learned alpha held at an end of its range (`AlphaParameters::pressed_bound`, carried in
//! `LearnedAlpha::pressed_bound`) and the job's `alpha_at_bound` caution: single-alpha
//! AC-BOPAH runs whose large alpha steps end at the clip, read against their final `xi` and the
//! sign of the validation probe's hypergradient, and a run with tiny steps that stays inside.

use std::ops::ControlFlow;

use bopah::data::continuous::ContinuousDataset;
use bopah::data::continuous_params::continuous_job_spec;
use bopah::rl::continuous::alpha::AlphaBound;
use bopah::rl::continuous::behaviour_data::behaviour_episodes;
use bopah::rl::envs::pendulum::PendulumVersion;
use bopah::training::cautions::{cautions, CautionCode};
use bopah::training::continuous::{run_continuous_job, Checkpointing, ContinuousReport};
use serde_json::json;

fn run(alpha_learning_rate: f64, seed: u64) -> ContinuousReport {
    let data = ContinuousDataset::from_collected(&behaviour_episodes(PendulumVersion::V1, 200, 6, 3).episodes);
    let params = json!({"steps": 60, "batch_size": 16, "hidden": 12, "heads": 2, "h_f": 10,
        "hypergradient_warmup": 20, "hypergradient_actions": 3, "hypergradient_trajectories": 1,
        "checkpoint_interval": 0, "eval_interval": 60, "alpha_learning_rate": alpha_learning_rate});
    let spec = continuous_job_spec("ac-bopah-single".parse().unwrap(), &params, data.episodes.len()).unwrap();
    run_continuous_job(
        &data,
        &spec,
        seed,
        &mut |_| ControlFlow::Continue(()),
        Checkpointing::default(),
    )
    .unwrap()
}

/// What the bound should be, from the report alone: `xi` exactly at the single alpha's clip
/// (0.75 or 500) and the probe's hypergradient pointing past it.
fn expected(report: &ContinuousReport) -> Option<AlphaBound> {
    let xi = report.alpha.as_ref().unwrap().xi[0];
    let g = report
        .validation_probe
        .as_ref()
        .unwrap()
        .trainer_hypergradient()
        .unwrap()[0];
    match () {
        _ if (xi - 0.75).abs() < 1e-12 && g < 0.0 => Some(AlphaBound::Floor),
        _ if (xi - 500.0).abs() < 1e-9 && g > 0.0 => Some(AlphaBound::Ceiling),
        _ => None,
    }
}

#[test]
fn a_single_alpha_held_at_its_clip_is_reported_and_cautioned_and_one_inside_is_not() {
    let mut pressed = 0;
    for seed in 0..4 {
        // Steps of 5 in log alpha: every hypergradient step ends at a clip.
        let report = run(5.0, seed);
        let alpha = report.alpha.as_ref().unwrap();
        assert!(alpha.hypergradient_steps >= 4, "{}", alpha.hypergradient_steps);
        assert_eq!(alpha.pressed_bound, expected(&report), "seed {seed}: xi {:?}", alpha.xi);
        let caution = cautions(&report, 300.0, 4)
            .into_iter()
            .find(|c| c.code == CautionCode::AlphaAtBound);
        assert_eq!(caution.is_some(), alpha.pressed_bound.is_some(), "seed {seed}");
        if let (Some(c), Some(bound)) = (caution, alpha.pressed_bound) {
            let end = if bound == AlphaBound::Floor { "floor" } else { "ceiling" };
            assert!(
                c.message.contains(&format!("at the {end} of its range")),
                "{}",
                c.message
            );
            pressed += 1;
        }
    }
    assert!(pressed > 0, "some run ends pressed against a bound");
    // Tiny steps from alpha 1 stay inside the range: nothing to report.
    let inside = run(1e-6, 0);
    let xi = inside.alpha.as_ref().unwrap().xi[0];
    assert!((xi - 1.0).abs() < 1e-3, "{xi}");
    assert_eq!(inside.alpha.as_ref().unwrap().pressed_bound, None);
    assert!(cautions(&inside, 300.0, 4)
        .iter()
        .all(|c| c.code != CautionCode::AlphaAtBound));
}
