//! Continuous-control jobs through the service: AC-BOPAH, its single-alpha variant, KLAC, BC,
//! VAE-BC, BCQ and BEAR trained on uploaded Pendulum behaviour data; each result and policy
//! file (and the result's cautions) against the library run of the same job; act in sample, mean and distribution modes
//! against a forward pass of the downloaded networks computed here; and refusals that store
//! nothing.

use bopah::data::continuous::parse_jsonl;
use bopah::data::continuous_params::continuous_job_spec;
use bopah::data::limits::DatasetLimits;
use bopah::training::cautions::cautions as cautions_of;
use bopah::training::continuous::run_continuous_job;
use rand::SeedableRng;
use serde_json::{json, Value};

use crate::helpers::{jsonl, pendulum_rows, spawn_app_with};

fn small(extra: Value) -> Value {
    let mut p = json!({
        "steps": 300, "batch_size": 32, "hidden": 16, "heads": 3,
        "eval_interval": 150, "eval_episodes": 2, "environment": "pendulum-v1",
    });
    for (k, v) in extra.as_object().unwrap() {
        p[k] = v.clone();
    }
    p
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

/// The observation standardised as the policy file says.
fn standardised(file: &Value, obs: &[f64]) -> Vec<f64> {
    let (mean, std) = (floats(&file["observation_mean"]), floats(&file["observation_std"]));
    obs.iter()
        .zip(mean.iter().zip(&std))
        .map(|(o, (m, s))| (o - m) / s)
        .collect()
}

/// The actor's outputs at a raw observation, from the policy file alone (f64).
fn forward(file: &Value, obs: &[f64], extra: &[f64]) -> Vec<f64> {
    let mut x = standardised(file, obs);
    // A VAE decoder's latent follows the observation.
    x.extend_from_slice(extra);
    network(&file["actor"], x)
}

/// A ReLU MLP of a policy file (`sizes`, `params`) at `x`, in f64.
fn network(net: &Value, mut x: Vec<f64>) -> Vec<f64> {
    let sizes: Vec<usize> = net["sizes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let params = floats(&net["params"]);
    let mut off = 0;
    for (l, w) in sizes.windows(2).enumerate() {
        let (fan_in, fan_out) = (w[0], w[1]);
        let mut y: Vec<f64> = params[off + fan_in * fan_out..off + fan_in * fan_out + fan_out].to_vec();
        for (i, xi) in x.iter().enumerate() {
            for (j, yj) in y.iter_mut().enumerate() {
                *yj += xi * params[off + i * fan_out + j];
            }
        }
        off += fan_in * fan_out + fan_out;
        if l + 2 < sizes.len() {
            y.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        x = y;
    }
    x
}

/// `log pi(a|s)` of a squashed action `a` in (-1, 1) under N(m, e^ls) pushed through tanh.
fn tanh_gaussian_log_prob(m: f64, ls: f64, a: f64) -> f64 {
    let a = a.clamp(-1.0 + 1e-6, 1.0 - 1e-6);
    let u = a.atanh();
    let z = (u - m) / ls.exp();
    -0.5 * z * z - ls - 0.5 * (2.0 * std::f64::consts::PI).ln() - (1.0 - a * a + 1e-6).ln()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn continuous_jobs_match_the_library_and_their_policies_answer_in_three_modes() {
    let app = spawn_app_with(2, |_| {}).await;
    // Six episodes of a briefly trained SAC on Pendulum-v1.
    let rows = pendulum_rows(300, 6, 1);
    let body = jsonl(&rows);
    let r = app
        .upload("name=pendulum&format=jsonl", Some("application/x-ndjson"), body.clone())
        .await;
    assert_eq!(r.status, 201, "{}", r.text());
    let dataset_id = r.json()["id"].as_str().unwrap().to_string();

    let ac_params = small(json!({
        "kl_hidden": 24, "h_f": 50, "hypergradient_warmup": 100, "hypergradient_actions": 4,
        "hypergradient_trajectories": 1, "centres": 4,
    }));
    let jobs = [
        ("ac-bopah", ac_params.clone()),
        (
            "ac-bopah-single",
            small(json!({"h_f": 50, "hypergradient_warmup": 100, "profile": "reference"})),
        ),
        // A gradient penalty that binds on every sample: the result cautions about it.
        ("klac", small(json!({"alpha": 3.0, "lipschitz": 1e-9}))),
        ("bc", small(json!({}))),
        ("vae-bc", small(json!({"hidden": 24}))),
        ("bcq", small(json!({"vae_hidden": 24, "phi": 0.2}))),
        ("bear", small(json!({"vae_hidden": 24, "warm_start": 100}))),
    ];
    let mut ids = Vec::new();
    for (alg, params) in &jobs {
        let r = app.submit(&dataset_id, alg, params.clone()).await;
        assert_eq!(r.status, 202, "{alg}: {}", r.text());
        ids.push(r.json()["id"].as_str().unwrap().to_string());
    }
    let dataset = parse_jsonl(std::io::Cursor::new(body.as_bytes()), &DatasetLimits::default()).unwrap();
    for ((alg, params), id) in jobs.iter().zip(&ids) {
        let job = app.wait_finished(id).await;
        assert_eq!(job["status"], "succeeded", "{alg}: {job}");
        let result = app.get(&format!("/v1/jobs/{id}/result")).await.json();
        assert_eq!(result["kind"], "continuous");
        assert_eq!(result["steps"], 300);
        let policy_id = result["policy_id"].as_str().unwrap();
        let file = app.get(&format!("/v1/policies/{policy_id}/download")).await.json();
        assert_eq!(file["format"], "bopah.continuous-policy");

        // The library run of the same job gives the same network and alpha, bit for bit.
        let spec = continuous_job_spec(alg.parse().unwrap(), params, dataset.episodes.len()).unwrap();
        let report = run_continuous_job(
            &dataset,
            &spec,
            7,
            &mut |_| std::ops::ControlFlow::Continue(()),
            Default::default(),
        )
        .unwrap();
        let served: Vec<f32> = floats(&file["actor"]["params"]).iter().map(|&x| x as f32).collect();
        assert_eq!(served, report.policy.actor.params, "{alg}: actor parameters");
        let cautions = result["cautions"].as_array().unwrap();
        let binds = cautions
            .iter()
            .filter(|c| c["code"] == "gradient_penalty_binds")
            .count();
        // KLAC's reward and KL critics; nobody else's at the default lipschitz 300.
        assert_eq!(binds, if *alg == "klac" { 2 } else { 0 }, "{alg}: {cautions:?}");
        let dim = report.policy.observation_dim() + report.policy.action_dim();
        assert_eq!(
            result["cautions"],
            serde_json::to_value(cautions_of(&report, spec.lipschitz, dim)).unwrap()
        );
        let evals: Vec<u64> = result["evaluations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["step"].as_u64().unwrap())
            .collect();
        assert_eq!(evals, vec![150, 300], "{alg}");
        for (e, l) in result["evaluations"]
            .as_array()
            .unwrap()
            .iter()
            .zip(&report.evaluations)
        {
            assert_eq!(e["mean_return"].as_f64().unwrap(), l.mean_return, "{alg}");
        }
        match *alg {
            "bc" | "vae-bc" | "bcq" | "bear" => {
                assert!(result["alpha"].is_null());
                assert_eq!(result["train_episodes"], 6, "the baselines train on all the data");
                let head = if matches!(*alg, "bc" | "bear") {
                    "tanh-gaussian"
                } else {
                    "vae-decoder"
                };
                assert_eq!(file["actor"]["head"], head);
                let ranking = &file["ranking"];
                match report.policy.ranking.as_ref() {
                    None => assert!(ranking.is_null(), "{alg}: no ranking"),
                    Some(r) => {
                        let critic: Vec<f32> = floats(&ranking["critic"]["params"]).iter().map(|&x| x as f32).collect();
                        assert_eq!(critic, r.critic.params, "{alg}: ranking critic");
                        assert_eq!(ranking["candidates"], 10);
                        assert_eq!(ranking["perturbation"].is_null(), *alg == "bear");
                    }
                }
            }
            _ => {
                assert_eq!(result["train_episodes"], 5);
                assert_eq!(result["validation_episodes"], 1);
                let xi = floats(&result["alpha"]["xi"]);
                assert_eq!(xi, report.alpha.as_ref().unwrap().xi, "{alg}: xi");
                let at = &file["alpha"]["at_states"];
                let distinct: std::collections::HashSet<Vec<u32>> = dataset
                    .episodes
                    .iter()
                    .flat_map(|e| &e.steps)
                    .map(|s| s.state.iter().map(|x| x.to_bits()).collect())
                    .collect();
                assert_eq!(at["alpha"].as_array().unwrap().len(), distinct.len());
                assert_eq!(
                    result["alpha"]["distinct_states"].as_u64().unwrap() as usize,
                    distinct.len()
                );
                let values = floats(&at["alpha"]);
                let (lo, hi) = (
                    result["alpha"]["min"].as_f64().unwrap(),
                    result["alpha"]["max"].as_f64().unwrap(),
                );
                assert!(values.iter().all(|v| (lo..=hi).contains(v)));
                match *alg {
                    "ac-bopah" => {
                        assert_eq!(result["alpha"]["parameterisation"], "rbf");
                        assert_eq!(xi.len(), 5, "4 centres + the remainder");
                        assert_eq!(result["alpha"]["centres"].as_array().unwrap().len(), 4);
                        // Hypergradient steps at 100, 150, ..., 300.
                        assert_eq!(result["alpha"]["hypergradient_steps"], 5);
                        assert!(xi.iter().all(|x| *x != 100.0), "xi moved from its start");
                        assert!(hi > lo, "alpha depends on the state");
                        let curve = result["validation_curve"].as_array().unwrap();
                        assert_eq!(curve.len(), 2);
                        assert!(curve
                            .iter()
                            .all(|p| p["critic_estimate"].is_f64() && p["is_estimate"].is_f64()));
                    }
                    "ac-bopah-single" => {
                        assert_eq!(result["alpha"]["parameterisation"], "global");
                        assert!((0.75..=500.0).contains(&xi[0]), "the reference profile's clip: {xi:?}");
                    }
                    _ => {
                        assert_eq!(result["alpha"]["parameterisation"], "fixed");
                        assert_eq!(xi, vec![3.0]);
                        assert!(values.iter().all(|v| (v - 3.0).abs() < 1e-12));
                    }
                }
            }
        }
    }

    // Act on the AC-BOPAH policy.
    let result = app.get(&format!("/v1/jobs/{}/result", ids[0])).await.json();
    let policy_id = result["policy_id"].as_str().unwrap().to_string();
    let file = app.get(&format!("/v1/policies/{policy_id}/download")).await.json();
    let meta = app.get(&format!("/v1/policies/{policy_id}")).await.json();
    assert_eq!(
        (
            meta["kind"].as_str(),
            meta["observation_dim"].as_i64(),
            meta["action_dim"].as_i64()
        ),
        (Some("continuous"), Some(3), Some(1))
    );
    assert!(meta["states"].is_null() && meta["actions"].is_null(), "{meta}");
    let max_action = file["max_action"].as_f64().unwrap();
    let observations = [[1.0, 0.0, 0.5], [-0.6, 0.8, -3.0], [0.0, -1.0, 7.5]];
    let act = |mode: &str, seed: Option<u64>| {
        let mut body = json!({"observations": observations, "mode": mode});
        if let Some(s) = seed {
            body["seed"] = json!(s);
        }
        let (app, path) = (&app, format!("/v1/policies/{policy_id}/act"));
        async move { app.post_json(&path, &body).await }
    };
    let mean = act("mean", None).await;
    assert_eq!(mean.status, 200, "{}", mean.text());
    let dist = act("distribution", None).await.json();
    for (i, o) in observations.iter().enumerate() {
        let out = forward(&file, o, &[]);
        let (m, ls) = (out[0], out[1].clamp(-20.0, 2.0));
        let a = mean.json()["actions"][i][0].as_f64().unwrap();
        assert!(
            (a - max_action * m.tanh()).abs() < 1e-4,
            "mean action {a} vs {}",
            max_action * m.tanh()
        );
        assert!((dist["mean"][i][0].as_f64().unwrap() - m).abs() < 1e-4);
        assert!((dist["std"][i][0].as_f64().unwrap() - ls.exp()).abs() < 1e-4 * (1.0 + ls.exp()));
        let lp = mean.json()["log_probs"][i].as_f64().unwrap();
        assert!((lp - tanh_gaussian_log_prob(m, ls, m.tanh())).abs() < 1e-3, "{lp}");
    }
    let (s1, s2) = (
        act("sample", Some(42)).await.json(),
        act("sample", Some(42)).await.json(),
    );
    assert_eq!(s1, s2, "a seed fixes the samples");
    assert_eq!(s1["seed"], 42);
    assert_ne!(s1["actions"], mean.json()["actions"]);
    for (i, o) in observations.iter().enumerate() {
        let out = forward(&file, o, &[]);
        let a = s1["actions"][i][0].as_f64().unwrap();
        assert!(a.abs() <= max_action);
        let lp = tanh_gaussian_log_prob(out[0], out[1].clamp(-20.0, 2.0), a / max_action);
        assert!(
            (s1["log_probs"][i].as_f64().unwrap() - lp).abs() < 2e-3,
            "sample log-prob"
        );
    }

    // best-of-n: the downloaded file's ranking (the reward critic's heads, 10 candidates)
    // applied to the same draws gives the served actions, and samples differ from them.
    assert_eq!(file["ranking"]["rule"], "best-of-n");
    assert_eq!(file["ranking"]["candidates"], 10);
    assert_eq!(
        file["ranking"]["more_critics"].as_array().map(Vec::len),
        Some(2),
        "the 3 heads of small()"
    );
    let served = act("best-of-n", Some(9)).await.json();
    assert_eq!(served["seed"], 9);
    let parsed: bopah::data::continuous_policy_file::ContinuousPolicyFile =
        serde_json::from_value(file.clone()).unwrap();
    let local = parsed.policy().expect("the downloaded file is a policy");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    for (i, o) in observations.iter().enumerate() {
        let obs: Vec<f32> = o.iter().map(|&x| x as f32).collect();
        let want = local.best_of_n(&obs, &mut rng).unwrap()[0];
        let got = served["actions"][i][0].as_f64().unwrap() as f32;
        assert!((got - want).abs() < 1e-6, "best-of-n {got} vs {want}");
        assert!(served["log_probs"][i].is_null(), "a ranked action has no density");
    }
    assert_ne!(served["actions"], act("sample", Some(9)).await.json()["actions"]);

    // The VAE-BC policy: its mean action decodes z = 0; it has no density and no Gaussian.
    let vae = app.get(&format!("/v1/jobs/{}/result", ids[4])).await.json();
    let vae_policy = vae["policy_id"].as_str().unwrap();
    let vae_file = app.get(&format!("/v1/policies/{vae_policy}/download")).await.json();
    let vae_path = format!("/v1/policies/{vae_policy}/act");
    let body = json!({"observations": observations, "mode": "mean"});
    let r = app.post_json(&vae_path, &body).await.json();
    for (i, o) in observations.iter().enumerate() {
        let u = forward(&vae_file, o, &[0.0, 0.0])[0];
        let a = r["actions"][i][0].as_f64().unwrap();
        assert!(
            (a - vae_file["max_action"].as_f64().unwrap() * u.tanh()).abs() < 1e-4,
            "{a} vs {u}"
        );
        assert!(r["log_probs"][i].is_null());
    }
    let body = json!({"observations": observations, "mode": "distribution"});
    let r = app.post_json(&vae_path, &body).await;
    assert_eq!((r.status, r.json()["error"]["field"].as_str()), (422, Some("mode")));
    let body = json!({"observations": observations, "mode": "best-of-n"});
    let r = app.post_json(&vae_path, &body).await;
    assert_eq!(
        (r.status, r.json()["error"]["field"].as_str()),
        (422, Some("mode")),
        "no critic to rank by"
    );

    // BCQ: the mean action decodes z = 0 and moves it by Phi tanh(f(s, a)), clipped.
    let bcq = app.get(&format!("/v1/jobs/{}/result", ids[5])).await.json();
    let bcq_policy = bcq["policy_id"].as_str().unwrap();
    let bcq_file = app.get(&format!("/v1/policies/{bcq_policy}/download")).await.json();
    let bcq_path = format!("/v1/policies/{bcq_policy}/act");
    let bcq_max = bcq_file["max_action"].as_f64().unwrap();
    let body = json!({"observations": observations, "mode": "mean"});
    let r = app.post_json(&bcq_path, &body).await.json();
    for (i, o) in observations.iter().enumerate() {
        let generated = forward(&bcq_file, o, &[0.0, 0.0])[0].tanh();
        let mut x = standardised(&bcq_file, o);
        x.push(generated);
        let f = network(&bcq_file["ranking"]["perturbation"], x)[0];
        let expected = bcq_max * (generated + 0.2 * f.tanh()).clamp(-1.0, 1.0);
        let a = r["actions"][i][0].as_f64().unwrap();
        assert!((a - expected).abs() < 1e-4, "BCQ mean action {a} vs {expected}");
    }
    // Its sample (the best of 10 candidates) is reproducible by seed, inside the action range,
    // and has no density.
    let body = json!({"observations": observations, "mode": "sample", "seed": 5});
    let (r1, r2) = (
        app.post_json(&bcq_path, &body).await.json(),
        app.post_json(&bcq_path, &body).await.json(),
    );
    assert_eq!(r1, r2);
    assert!(floats(&r1["actions"][0]).iter().all(|a| a.abs() <= bcq_max));
    assert!(r1["log_probs"][0].is_null(), "a ranked action has no density");

    // Bad act bodies name the field.
    let path = format!("/v1/policies/{policy_id}/act");
    let cases = [
        (
            json!({"observations": [[1.0, 0.0, 0.5], [1.0, 0.0]]}),
            422,
            "observation_shape",
            "observations[1]",
        ),
        (
            json!({"observations": [[1.0, 0.0, "x"]]}),
            422,
            "invalid_request",
            "observations[0][2]",
        ),
        (json!({"observations": []}), 422, "invalid_request", "observations"),
        (
            json!({"observations": [[1.0, 0.0, 0.5]], "mode": "greedy"}),
            422,
            "invalid_request",
            "mode",
        ),
        (json!({"states": [0]}), 422, "invalid_request", "states"),
    ];
    for (body, status, code, field) in cases {
        let r = app.post_json(&path, &body).await;
        assert_eq!(
            (r.status, r.error_code().as_str()),
            (status, code),
            "{body}: {}",
            r.text()
        );
        assert_eq!(r.json()["error"]["field"], field, "{body}");
    }

    // Refusals: nothing queued.
    let before = app.stored().await.1;
    let refusals = [
        ("basic-rl", json!({}), "unsupported_kind", "algorithm"),
        ("bcq", json!({"phi": 0}), "invalid_params", "params.phi"),
        ("bear", json!({"alpha": 1}), "invalid_params", "params.alpha"),
        ("ac-bopah", json!({"h_f": 0}), "invalid_params", "params.h_f"),
        ("klac", json!({"centres": 3}), "invalid_params", "params.centres"),
        (
            "bc",
            json!({"environment": "hopper"}),
            "invalid_params",
            "params.environment",
        ),
    ];
    for (alg, params, code, field) in refusals {
        let r = app.submit(&dataset_id, alg, params.clone()).await;
        assert_eq!(
            (r.status, r.error_code().as_str()),
            (422, code),
            "{alg} {params}: {}",
            r.text()
        );
        assert_eq!(r.json()["error"]["field"], field);
    }
    // Pendulum evaluation needs Pendulum's shapes: a dataset with 2-D states is refused.
    let flat: Vec<Value> = rows
        .iter()
        .map(|r| {
            let mut r = r.clone();
            r["state"] = json!([r["state"][0], r["state"][1]]);
            r["next_state"] = json!([r["next_state"][0], r["next_state"][1]]);
            r
        })
        .collect();
    let r = app
        .upload("name=flat&format=jsonl", Some("application/x-ndjson"), jsonl(&flat))
        .await;
    assert_eq!(r.status, 201, "{}", r.text());
    let flat_id = r.json()["id"].as_str().unwrap().to_string();
    let r = app.submit(&flat_id, "bc", json!({"environment": "pendulum-v1"})).await;
    assert_eq!(
        (r.status, r.error_code().as_str()),
        (422, "invalid_params"),
        "{}",
        r.text()
    );
    assert_eq!(r.json()["error"]["field"], "params.environment");
    assert_eq!(app.stored().await.1, before);
    app.stop().await;
}
