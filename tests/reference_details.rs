//! The authors' details of AC-BOPAH (issue 12 §1) as job parameters, for the ablation of
//! `bopah bench ablation`: each one named at its default value trains the very run it trains
//! without it (and keeps the job's fingerprint, so kept runs and checkpoints stay valid), and
//! each one turned off trains another run, so the switch reaches the trainer. The same holds
//! for this project's conservative valid critic (`valid_conservatism`, 0 by default).

use std::ops::ControlFlow;

use bopah::data::continuous::ContinuousDataset;
use bopah::data::continuous_params::continuous_job_spec;
use bopah::rl::continuous::behaviour_data::behaviour_episodes;
use bopah::rl::envs::pendulum::PendulumVersion;
use bopah::training::continuous::{run_continuous_job, Checkpointing, ContinuousReport};
use serde_json::{json, Value};

fn dataset() -> ContinuousDataset {
    let episodes = behaviour_episodes(PendulumVersion::V1, 200, 5, 3).episodes;
    ContinuousDataset::from_collected(&episodes)
}

fn base() -> Value {
    json!({"steps": 60, "batch_size": 16, "hidden": 12, "heads": 2, "kl_hidden": 16, "h_f": 10,
        "hypergradient_warmup": 20, "hypergradient_actions": 3, "hypergradient_trajectories": 1,
        "centres": 3, "checkpoint_interval": 0})
}

fn with(key: &str, value: &Value) -> Value {
    let mut p = base();
    p[key] = value.clone();
    p
}

fn run(data: &ContinuousDataset, alg: &str, params: &Value) -> (ContinuousReport, String) {
    let spec = continuous_job_spec(alg.parse().unwrap(), params, data.episodes.len()).unwrap();
    let report = run_continuous_job(
        data,
        &spec,
        5,
        &mut |_| ControlFlow::Continue(()),
        Checkpointing::default(),
    )
    .unwrap();
    (report, spec.fingerprint(5))
}

#[test]
fn each_detail_at_its_default_is_the_run_without_it_and_turned_off_is_another() {
    let data = dataset();
    let (plain, plain_fingerprint) = run(&data, "ac-bopah", &base());
    let xi = |r: &ContinuousReport| r.alpha.as_ref().expect("a learned alpha").xi.clone();
    assert_eq!(plain.alpha.as_ref().unwrap().hypergradient_steps, 5);
    let cases = [
        ("bootstrap", json!("per_sample"), json!("per_minibatch")),
        ("kl_total_loss", json!(true), json!(false)),
        ("dep_gradient_scale", json!(0.1), json!(1.0)),
        (
            "importance_weights",
            json!("discount_inside_clip"),
            json!("discount_outside_clip"),
        ),
        ("valid_conservatism", json!(0.0), json!(5.0)),
    ];
    for (key, default, off) in cases {
        let (same, fingerprint) = run(&data, "ac-bopah", &with(key, &default));
        assert_eq!(fingerprint, plain_fingerprint, "{key} = {default}: the fingerprint");
        assert_eq!(same.policy, plain.policy, "{key} = {default}: the actor");
        assert_eq!(xi(&same), xi(&plain), "{key} = {default}: xi");
        let (other, other_fingerprint) = run(&data, "ac-bopah", &with(key, &off));
        assert_ne!(other_fingerprint, plain_fingerprint, "{key} = {off}: the fingerprint");
        assert_ne!(xi(&other), xi(&plain), "{key} = {off} changes where alpha goes");
    }
}

#[test]
fn the_per_feature_scale_changes_alpha_only_through_adams_epsilon() {
    // Adam's step `m_hat / (sqrt(v_hat) + eps)` is the same for a gradient scaled by c > 0
    // but for eps, which becomes eps / c. So the authors' 0.1 on the per-feature gradient
    // is the whole gradient with eps 1e-7 instead of 1e-8: alpha moves the same to many digits.
    let data = dataset();
    let log_xi = |scale: f64| -> Vec<f64> {
        let (report, _) = run(&data, "ac-bopah", &with("dep_gradient_scale", &json!(scale)));
        report.alpha.unwrap().xi.iter().map(|x| x.ln()).collect()
    };
    let (tenth, whole) = (log_xi(0.1), log_xi(1.0));
    // The per-feature parts, which only the scaled gradient moves: ln xi about its mean.
    let mean = tenth.iter().sum::<f64>() / tenth.len() as f64;
    let spread = tenth.iter().map(|l| (l - mean).abs()).fold(0.0, f64::max);
    let apart = tenth.iter().zip(&whole).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    eprintln!("per-feature spread {spread:e}, the two scales apart by {apart:e}");
    assert!(spread > 1e-3, "the per-feature parts moved ({spread})");
    assert!(
        apart < 1e-6 * spread,
        "the scales apart by {apart}, the per-feature spread {spread}"
    );
}

#[test]
fn bad_details_are_named() {
    let data = dataset();
    let n = data.episodes.len();
    for (alg, key, value) in [
        ("ac-bopah", "bootstrap", json!("per_batch")),
        ("ac-bopah", "bootstrap", json!(1)),
        ("ac-bopah", "kl_total_loss", json!("no")),
        ("ac-bopah", "dep_gradient_scale", json!(0)),
        ("ac-bopah", "dep_gradient_scale", json!(f64::MAX)),
        ("ac-bopah", "importance_weights", json!("inside")),
        ("ac-bopah-single", "kl_total_loss", json!(false)),
        ("klac", "dep_gradient_scale", json!(1.0)),
        ("ac-bopah", "valid_conservatism", json!(-1.0)),
        ("ac-bopah", "valid_conservatism", json!("high")),
        ("klac", "valid_conservatism", json!(1.0)),
        ("bcq", "bootstrap", json!("per_minibatch")),
    ] {
        let params = if alg == "ac-bopah" {
            with(key, &value)
        } else {
            json!({ key: value })
        };
        let e = continuous_job_spec(alg.parse().unwrap(), &params, n)
            .map(|_| ())
            .unwrap_err();
        assert_eq!(e.field, key, "{alg} {key} = {value}: {e}");
    }
    // The per-feature scale belongs to the reference profile's shared level.
    let mut p = with("dep_gradient_scale", &json!(1.0));
    p["profile"] = json!("paper");
    let e = continuous_job_spec("ac-bopah".parse().unwrap(), &p, n).unwrap_err();
    assert_eq!(e.field, "dep_gradient_scale");
    assert!(e.message.contains("reference"), "{e}");
}
