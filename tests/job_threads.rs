//! A job's `threads` parameter changes who computes, not what: AC-BOPAH and KLAC runs on 1, 2
//! and 3 threads give the same networks, alpha, curves and evaluations bit for bit (the heads,
//! the actor's critic gradients and the hypergradient's trajectories are the pieces that run
//! apart), and the hypergradient alone agrees across thread counts on the same draws.

use std::ops::ControlFlow;

use bopah::data::continuous::ContinuousDataset;
use bopah::data::continuous_params::continuous_job_spec;
use bopah::jobs::threads::JobThreads;
use bopah::rl::continuous::behaviour_data::behaviour_episodes;
use bopah::rl::envs::pendulum::PendulumVersion;
use bopah::training::continuous::{run_continuous_job_with, Checkpointing, ContinuousReport};
use serde_json::json;

fn run(data: &ContinuousDataset, alg: &str, threads: usize) -> ContinuousReport {
    let mut p = json!({"steps": 120, "batch_size": 16, "hidden": 12, "heads": 5, "eval_interval": 60,
        "eval_episodes": 1, "environment": "pendulum-v0", "kl_hidden": 20, "threads": threads});
    if alg == "ac-bopah" {
        p["h_f"] = json!(20);
        p["hypergradient_warmup"] = json!(40);
        p["hypergradient_actions"] = json!(3);
        p["centres"] = json!(3);
    }
    let spec = continuous_job_spec(alg.parse().unwrap(), &p, data.episodes.len()).unwrap();
    assert_eq!(spec.threads, threads);
    run_continuous_job_with(
        &JobThreads::new(threads),
        data,
        &spec,
        7,
        &mut |_| ControlFlow::Continue(()),
        Checkpointing::default(),
    )
    .unwrap()
}

#[test]
fn ac_bopah_and_klac_give_the_same_numbers_on_any_number_of_threads() {
    let episodes = behaviour_episodes(PendulumVersion::V1, 200, 10, 3).episodes;
    let data = ContinuousDataset::from_collected(&episodes);
    for alg in ["ac-bopah", "klac"] {
        let one = run(&data, alg, 1);
        for threads in [2, 3] {
            let many = run(&data, alg, threads);
            assert_eq!(one.policy, many.policy, "{alg} on {threads} threads: actor");
            assert_eq!(one.alpha, many.alpha, "{alg} on {threads} threads: xi");
            assert_eq!(one.validation_curve, many.validation_curve, "{alg}: curve");
            assert_eq!(one.evaluations, many.evaluations, "{alg}: evaluations");
        }
        if alg == "ac-bopah" {
            // Alpha moved: the hypergradient (run on the threads) took part.
            let xi = &one.alpha.as_ref().expect("a learned alpha").xi;
            assert!(xi.iter().any(|&x| (x - 1.0).abs() > 1e-9), "xi = {xi:?}");
        }
    }
}
