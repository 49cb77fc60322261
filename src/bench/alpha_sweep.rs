//! The paper's Figure 1 (§5.1): one 20-state random MDP per trial, 100 episodes from
//! `mu = 0.7 pi* + 0.3 uniform`, halves as train / valid; `rho` of the KL-regularised train
//! solution in the train, valid and true MDPs against a global alpha (1a), and against separate
//! alphas for odd and even states (1b). Averaged over trials like the paper's 300.

use std::path::PathBuf;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::plot::{heat_map, line_panels, Panel, Series};
use crate::rl::envs::random_mdp::{generate, mixed_behaviour, sample_trajectories, RandomMdpSpec};
use crate::rl::tabular::algorithm::{solve_quietly, TabularAlgorithm};
use crate::rl::tabular::evaluation::rho;
use crate::rl::tabular::kl_policy_iteration::{kl_regularised_policy_iteration, Start, POLICY_TOLERANCE};

#[derive(Debug, Clone)]
pub struct AlphaSweep {
    pub seed: u64,
    pub trials: usize,
    pub out: PathBuf,
    pub grid_1d: usize,
    pub grid_2d: usize,
}

fn log_grid(n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n)
        .map(|i| lo * (hi / lo).powf(i as f64 / (n - 1).max(1) as f64))
        .collect()
}

/// Per trial: for each alpha vector, `(rho_train, rho_valid, rho_true)`, plus BasicRL's true value.
fn trial(seed: u64, alphas: &[Vec<f64>]) -> (Vec<[f64; 3]>, f64) {
    let spec = RandomMdpSpec {
        states: 20,
        ..Default::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let env = generate(&spec, &mut rng);
    let mu = mixed_behaviour(&env.mdp, 0.7);
    let trajs = sample_trajectories(&env, &mu, 100, 50, &mut rng);
    let problem = env.problem(&env.mdp.reward, &mu, &trajs);
    let (train, valid) = problem.fold_models(2).swap_remove(0);
    let behaviour = crate::rl::tabular::BehaviourPolicy::new(mu.clone());
    let basic = rho(&env.mdp, &solve_quietly(&problem, &TabularAlgorithm::BasicRl).policy);
    let mut warm: Option<crate::rl::tabular::KlRegularisedSolution> = None;
    let values = alphas
        .iter()
        .map(|alpha| {
            let sol = kl_regularised_policy_iteration(
                &train,
                &behaviour,
                alpha,
                warm.as_ref().map_or(Start::Uniform, Start::SameModel),
                POLICY_TOLERANCE,
            );
            let v = [
                rho(&train, &sol.policy),
                rho(&valid, &sol.policy),
                rho(&env.mdp, &sol.policy),
            ];
            warm = Some(sol);
            v
        })
        .collect();
    (values, basic)
}

fn mean_over_trials(cfg: &AlphaSweep, alphas: &[Vec<f64>]) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, f64) {
    let per: Vec<(Vec<[f64; 3]>, f64)> = (0..cfg.trials as u64)
        .into_par_iter()
        .map(|t| trial(cfg.seed + t, alphas))
        .collect();
    let n = per.len() as f64;
    let mut mean = vec![[0.0; 3]; alphas.len()];
    let mut sq = vec![[0.0; 3]; alphas.len()];
    for (vals, _) in &per {
        for (i, v) in vals.iter().enumerate() {
            for k in 0..3 {
                mean[i][k] += v[k] / n;
                sq[i][k] += v[k] * v[k] / n;
            }
        }
    }
    let se = mean
        .iter()
        .zip(&sq)
        .map(|(m, s)| {
            let mut e = [0.0; 3];
            for k in 0..3 {
                e[k] = ((s[k] - m[k] * m[k]).max(0.0) * n / (n - 1.0).max(1.0) / n).sqrt();
            }
            e
        })
        .collect();
    let basic = per.iter().map(|p| p.1).sum::<f64>() / n;
    (mean, se, basic)
}

pub fn run(cfg: &AlphaSweep) -> anyhow::Result<()> {
    std::fs::create_dir_all(&cfg.out)?;
    let grid = log_grid(cfg.grid_1d, 1e-3, 1e2);
    let alphas: Vec<Vec<f64>> = grid.iter().map(|&a| vec![a; 20]).collect();
    let (mean, se, basic) = mean_over_trials(cfg, &alphas);
    let mut w = csv::Writer::from_path(cfg.out.join("figure1a.csv"))?;
    w.write_record([
        "alpha",
        "rho_train",
        "rho_valid",
        "rho_true",
        "se_train",
        "se_valid",
        "se_true",
        "rho_true_basic_rl",
    ])?;
    for (i, a) in grid.iter().enumerate() {
        let m = mean[i];
        let e = se[i];
        w.write_record([a, &m[0], &m[1], &m[2], &e[0], &e[1], &e[2], &basic].map(|x| x.to_string()))?;
    }
    w.flush()?;
    let best_valid = (0..grid.len())
        .max_by(|&i, &j| mean[i][1].partial_cmp(&mean[j][1]).unwrap())
        .unwrap();
    let best_true = (0..grid.len())
        .max_by(|&i, &j| mean[i][2].partial_cmp(&mean[j][2]).unwrap())
        .unwrap();
    let curve = |k: usize, label: &str| Series {
        label: label.into(),
        points: grid
            .iter()
            .enumerate()
            .map(|(i, &a)| (a, mean[i][k], se[i][k]))
            .collect(),
    };
    let panel = Panel {
        title: format!(
            "Figure 1a: global alpha ({} trials); best valid alpha {:.3}, best true alpha {:.3}",
            cfg.trials, grid[best_valid], grid[best_true]
        ),
        x_label: "alpha".into(),
        y_label: "rho".into(),
        log_x: true,
        y_floor: None,
        legend_below: false,
        series: vec![
            curve(0, "train MDP"),
            curve(1, "valid MDP"),
            curve(2, "true MDP"),
            Series {
                label: "BasicRL (true MDP)".into(),
                points: grid.iter().map(|&a| (a, basic, 0.0)).collect(),
            },
        ],
    };
    line_panels(&cfg.out.join("figure1a.svg"), &[panel], 1, (760, 480))?;

    // 1b: odd / even states.
    let g2 = log_grid(cfg.grid_2d, 1e-3, 1e2);
    let mut pairs = Vec::new();
    for &odd in &g2 {
        for &even in &g2 {
            pairs.push(
                (0..20)
                    .map(|s| if s % 2 == 1 { odd } else { even })
                    .collect::<Vec<f64>>(),
            );
        }
    }
    let (m2, _, _) = mean_over_trials(cfg, &pairs);
    let mut w = csv::Writer::from_path(cfg.out.join("figure1b.csv"))?;
    w.write_record(["alpha_odd", "alpha_even", "rho_train", "rho_valid", "rho_true"])?;
    for (i, &odd) in g2.iter().enumerate() {
        for (j, &even) in g2.iter().enumerate() {
            let m = m2[i * g2.len() + j];
            w.write_record([odd, even, m[0], m[1], m[2]].map(|x| x.to_string()))?;
        }
    }
    w.flush()?;
    let argmax = |k: usize| {
        (0..m2.len())
            .max_by(|&a, &b| m2[a][k].partial_cmp(&m2[b][k]).unwrap())
            .unwrap()
    };
    let (bv, bt) = (argmax(1), argmax(2));
    let cell = |i: usize| ((i % g2.len()) as f64 + 0.3, (i / g2.len()) as f64 + 0.2);
    for (k, name) in [(1usize, "valid"), (2, "true")] {
        let values: Vec<Vec<f64>> = (0..g2.len())
            .map(|i| (0..g2.len()).map(|j| m2[i * g2.len() + j][k]).collect())
            .collect();
        heat_map(
            &cfg.out.join(format!("figure1b_{name}.svg")),
            &format!("Figure 1b: rho in the {name} MDP (x: best valid, *: best true)"),
            "alpha (even states)",
            "alpha (odd states)",
            &g2,
            &g2,
            &values,
            &[(cell(bv).0, cell(bv).1, "x"), (cell(bt).0, cell(bt).1, "*")],
        )?;
    }
    Ok(())
}
