//! Reproduce every value of the fixture computed by the authors' code
//! (`tests/fixtures/bopah_tabular_seed0_zeta0.9.json`).

use bopah::data::TabularProblemFile;
use bopah::rl::tabular::algorithm::{solve_quietly, TabularAlgorithm};
use bopah::rl::tabular::baselines::{policy_iteration, RAMDP_KAPPAS, ROBUST_DELTAS, SPIBB_N_WEDGES};
use bopah::rl::tabular::kl_policy_iteration::{Start, POLICY_TOLERANCE};
use bopah::rl::tabular::mdp::uniform_policy;
use bopah::rl::tabular::{
    hypergradient, kl_regularised_policy_iteration, rho, AlphaParameterisation, BehaviourPolicy, BopahConfig, Profile,
};
use serde_json::Value;

fn fixture_text() -> String {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/bopah_tabular_seed0_zeta0.9.json"
    );
    std::fs::read_to_string(path).expect("fixture readable")
}

struct Fixture {
    raw: Value,
    problems: Vec<(&'static str, TabularProblemFile)>,
}

fn fixture() -> Fixture {
    let text = fixture_text();
    let raw: Value = serde_json::from_str(&text).unwrap();
    let problems = ["N10", "N100"]
        .into_iter()
        .map(|n| {
            (
                n,
                TabularProblemFile::parse(&text, &format!("{n}.trajectories")).unwrap(),
            )
        })
        .collect();
    Fixture { raw, problems }
}

/// `raw["N10"]["V_ramdp_0.001"]` for `"N10.V_ramdp_0.001"`: only the first dot separates.
fn at<'a>(raw: &'a Value, dotted: &str) -> Option<&'a Value> {
    match dotted.split_once('.') {
        Some((head, rest)) if raw.get(head).is_some() => raw.get(head)?.get(rest),
        _ => raw.get(dotted),
    }
}

fn key_f64(raw: &Value, dotted: &str) -> f64 {
    at(raw, dotted)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("{dotted}"))
}

fn key_vec(raw: &Value, dotted: &str) -> Vec<f64> {
    at(raw, dotted)
        .and_then(Value::as_array)
        .unwrap_or_else(|| panic!("{dotted}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn grid_key(x: f64) -> String {
    if x.fract() == 0.0 {
        format!("{}", x as i64)
    } else {
        format!("{x}")
    }
}

#[test]
fn optimal_behaviour_and_uniform_values_match_the_fixture() {
    let f = fixture();
    let p = &f.problems[0].1;
    let truth = p.true_mdp.as_ref().unwrap();
    let (_, v, _) = policy_iteration(truth);
    assert!((v[0] - key_f64(&f.raw, "V_opt")).abs() < 1e-9);
    assert!((rho(truth, &p.behaviour_policy) - key_f64(&f.raw, "V_b")).abs() < 1e-9);
    assert!((rho(truth, &uniform_policy(p.states, p.actions)) - key_f64(&f.raw, "V_unif")).abs() < 1e-9);
}

#[test]
fn every_baseline_value_over_its_grid_matches_the_fixture() {
    let f = fixture();
    for (n, p) in &f.problems {
        let truth = p.true_mdp.as_ref().unwrap();
        let prob = p.problem();
        let mut cases: Vec<(String, TabularAlgorithm)> = vec![("V_mbrl".into(), TabularAlgorithm::BasicRl)];
        for k in RAMDP_KAPPAS {
            cases.push((format!("V_ramdp_{}", grid_key(k)), TabularAlgorithm::Ramdp { kappa: k }));
        }
        for d in ROBUST_DELTAS {
            cases.push((
                format!("V_rmdp_{}", grid_key(d)),
                TabularAlgorithm::RobustMdp { delta: d },
            ));
        }
        for w in SPIBB_N_WEDGES {
            cases.push((
                format!("V_spibb_{}", grid_key(w)),
                TabularAlgorithm::Spibb { n_wedge: w },
            ));
        }
        for (key, alg) in cases {
            let expected = key_f64(&f.raw, &format!("{n}.{key}"));
            let got = rho(truth, &solve_quietly(&prob, &alg).policy);
            assert!(
                (got - expected).abs() < 1e-8,
                "{n}.{key}: got {got}, fixture {expected}"
            );
        }
    }
}

#[test]
fn initial_hypergradients_match_the_fixture_for_one_and_fifty_parameters() {
    let f = fixture();
    for (n, p) in &f.problems {
        let prob = p.problem();
        let (train, valid) = &prob.fold_models(2)[0];
        let init = (1.0 / p.trajectories.len() as f64).max(0.001);
        for dof in [1usize, 50] {
            let param = AlphaParameterisation::Tied { states: p.states, dof };
            let alpha = param.alpha(&vec![init; dof]);
            let mu = BehaviourPolicy::new(p.behaviour_policy.clone());
            let sol = kl_regularised_policy_iteration(train, &mu, &alpha, Start::Uniform, POLICY_TOLERANCE);
            let g = hypergradient(train, valid, &mu, &param, &alpha, &sol).per_parameter;
            let expected = key_vec(&f.raw, &format!("{n}.fold0_initial_grad_D{dof}"));
            for (i, (a, b)) in g.iter().zip(&expected).enumerate() {
                assert!((a - b).abs() < 1e-6, "{n} D={dof} [{i}]: got {a}, fixture {b}");
            }
        }
    }
}

fn reference_bopah(
    p: &TabularProblemFile,
    dof: usize,
    initial_alpha: Option<f64>,
) -> bopah::rl::tabular::algorithm::TabularOutcome {
    let mut config = BopahConfig::new(Profile::Reference);
    config.initial_alpha = initial_alpha;
    let alg = TabularAlgorithm::Bopah {
        parameterisation: AlphaParameterisation::Tied { states: p.states, dof },
        config,
    };
    solve_quietly(&p.problem(), &alg)
}

#[test]
fn reference_profile_bopah_reproduces_final_alphas_and_values() {
    let f = fixture();
    // N = 100 with one global alpha is checked separately below: its path is chaotic.
    for (n, dof) in [("N10", 1usize), ("N10", 50), ("N100", 50)] {
        let p = &f.problems.iter().find(|(k, _)| *k == n).unwrap().1;
        let truth = p.true_mdp.as_ref().unwrap();
        let out = reference_bopah(p, dof, None);
        let alpha = out.alpha.unwrap();
        let expected = key_vec(&f.raw, &format!("{n}.bopah_D{dof}_alpha_final"));
        assert_eq!(alpha.len(), expected.len());
        for (i, (a, b)) in alpha.iter().zip(&expected).enumerate() {
            assert!((a - b).abs() < 1e-4, "{n} D={dof} alpha[{i}]: got {a}, fixture {b}");
        }
        let value = rho(truth, &out.policy);
        let ev = key_f64(&f.raw, &format!("{n}.V_bopah_2_{dof}"));
        assert!((value - ev).abs() < 1e-4, "{n} D={dof}: value {value}, fixture {ev}");
    }
}

/// For N = 100 and D = 1 the reference's update `psi <- max(psi + 0.01 clip(g), 0.001)` does not
/// converge: alpha oscillates irregularly between about 0.002 and 0.035 for all 3000 steps, and
/// a change of 1e-12 in the initial alpha changes the alpha after 3000 steps by more than 1e-3.
/// No implementation (nor numpy on another BLAS) can reproduce the fixture's last iterate to
/// 1e-4, so this checks the properties that do carry over: the sensitivity itself, that the
/// fixture's final alpha lies inside the band our path visits, and that the value is close.
#[test]
fn reference_profile_global_alpha_on_n100_is_chaotic_and_brackets_the_fixture() {
    let f = fixture();
    let p = &f.problems.iter().find(|(k, _)| *k == "N100").unwrap().1;
    let truth = p.true_mdp.as_ref().unwrap();
    let a = reference_bopah(p, 1, Some(0.01));
    let b = reference_bopah(p, 1, Some(0.01 + 1e-12));
    let (fa, fb) = (a.alpha.as_ref().unwrap()[0], b.alpha.as_ref().unwrap()[0]);
    assert!((fa - fb).abs() > 1e-3, "expected sensitivity, got {fa} vs {fb}");
    let tail: Vec<f64> = a.validation_curve[2000..].iter().map(|c| c.alpha_mean).collect();
    let (lo, hi) = tail
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(l, h), &x| (l.min(x), h.max(x)));
    let fixture_alpha = key_vec(&f.raw, "N100.bopah_D1_alpha_final")[0];
    assert!(
        lo < fixture_alpha && fixture_alpha < hi,
        "{fixture_alpha} outside [{lo}, {hi}]"
    );
    let ev = key_f64(&f.raw, "N100.V_bopah_2_1");
    for out in [&a, &b] {
        let v = rho(truth, &out.policy);
        assert!((v - ev).abs() < 0.005, "value {v} far from fixture {ev}");
    }
}
