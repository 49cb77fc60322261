//! Speed and scale benchmarks for the tabular engine.
//!
//! * `bopah bench speed`: median wall time of BOPAH runs (both profiles, D = 1 and D = S) on a
//!   problem file, e.g. the fixture's N = 100 data, next to the authors' Python seconds.
//! * `bopah bench scale-problem`: writes a large random problem file (default 10,000 states x 10
//!   actions, 10^6 logged transitions) for timing `bopah tabular solve` at scale.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::TabularProblemFile;
use crate::rl::envs::random_mdp::{sample_trajectories, Protocol, RandomMdp};
use crate::rl::tabular::algorithm::{solve_quietly, TabularAlgorithm};
use crate::rl::tabular::mdp::FiniteMdp;
use crate::rl::tabular::{AlphaParameterisation, BopahConfig, Profile};

/// One timed configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Timing {
    pub profile: String,
    pub dof: usize,
    pub repeats: usize,
    pub median_seconds: f64,
    pub min_seconds: f64,
    pub iterations: usize,
}

/// Time BOPAH on `file`, `repeats` times per configuration, single-threaded.
pub fn bopah_timings(file: &TabularProblemFile, repeats: usize) -> Vec<Timing> {
    let problem = file.problem();
    let mut out = Vec::new();
    for profile in [Profile::Reference, Profile::Paper] {
        for dof in [file.states, 1] {
            let alg = TabularAlgorithm::Bopah {
                parameterisation: AlphaParameterisation::Tied {
                    states: file.states,
                    dof,
                },
                config: BopahConfig::new(profile),
            };
            let mut secs = Vec::new();
            let mut iterations = 0;
            for _ in 0..repeats.max(1) {
                let t = Instant::now();
                let r = solve_quietly(&problem, &alg);
                secs.push(t.elapsed().as_secs_f64());
                iterations = r.iterations;
            }
            secs.sort_by(|a, b| a.partial_cmp(b).unwrap());
            out.push(Timing {
                profile: format!("{profile:?}").to_lowercase(),
                dof,
                repeats: secs.len(),
                median_seconds: secs[secs.len() / 2],
                min_seconds: secs[0],
                iterations,
            });
        }
    }
    out
}

/// A sparse random MDP with `successors` next states per pair, rewards on every 97th state,
/// a Dirichlet(1) behaviour policy; writes a problem file with `transitions` logged steps in
/// episodes of `horizon` steps. No `T` is written (it would be dense).
pub fn write_scale_problem(
    path: &Path,
    states: usize,
    actions: usize,
    transitions: usize,
    horizon: usize,
    seed: u64,
) -> anyhow::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let successors = 5usize;
    let mut row_ptr = vec![0];
    let (mut next, mut prob) = (Vec::new(), Vec::new());
    for _ in 0..states * actions {
        let w: Vec<f64> = (0..successors).map(|_| -rng.gen::<f64>().max(1e-300).ln()).collect();
        let z: f64 = w.iter().sum();
        for wi in w {
            next.push(rng.gen_range(0..states));
            prob.push(wi / z);
        }
        row_ptr.push(next.len());
    }
    let reward: Vec<f64> = (0..states * actions)
        .map(|k| {
            if (k / actions).is_multiple_of(97) {
                rng.gen()
            } else {
                0.0
            }
        })
        .collect();
    let mu: Vec<f64> = (0..states)
        .flat_map(|_| {
            let w: Vec<f64> = (0..actions).map(|_| -rng.gen::<f64>().max(1e-300).ln()).collect();
            let z: f64 = w.iter().sum();
            w.into_iter().map(move |x| x / z)
        })
        .collect();
    let mdp = FiniteMdp::new(states, actions, 0.95, 0, reward, row_ptr, next, prob);
    let env = RandomMdp {
        protocol: Protocol::Bopah,
        mdp,
        goal: 0,
        absorbing: None,
        candidate_values: Vec::new(),
    };
    let episodes = transitions.div_ceil(horizon);
    let trajs = sample_trajectories(&env, &mu, episodes, horizon, &mut rng);
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    write!(
        f,
        "{{\"S\":{states},\"A\":{actions},\"gamma\":0.95,\"initial_state\":0,\"absorbing_state\":null,"
    )?;
    let table = |f: &mut std::io::BufWriter<std::fs::File>, name: &str, v: &[f64]| -> std::io::Result<()> {
        write!(f, "\"{name}\":[")?;
        for (s, row) in v.chunks(actions).enumerate() {
            if s > 0 {
                write!(f, ",")?;
            }
            write!(
                f,
                "[{}]",
                row.iter().map(|x| format!("{x}")).collect::<Vec<_>>().join(",")
            )?;
        }
        write!(f, "],")
    };
    table(&mut f, "R", &env.mdp.reward)?;
    table(&mut f, "pi_b", &mu)?;
    write!(f, "\"trajectories\":[")?;
    let mut written = 0;
    for (i, t) in trajs.iter().enumerate() {
        if written == transitions {
            break;
        }
        if i > 0 {
            write!(f, ",")?;
        }
        write!(f, "[")?;
        for (j, step) in t.iter().enumerate() {
            if written == transitions {
                break;
            }
            if j > 0 {
                write!(f, ",")?;
            }
            write!(
                f,
                "[{},{},{},{}]",
                step.state, step.action, step.reward, step.next_state
            )?;
            written += 1;
        }
        write!(f, "]")?;
    }
    write!(f, "]}}")?;
    f.flush()?;
    Ok(())
}
