//! Random MDPs for the §7.1 experiment, the zeta-optimal behaviour policy, and trajectory
//! sampling, all driven by one caller-supplied seeded RNG.
//!
//! * BOPAH protocol (default; `finite_mdp.py`): the last state is absorbing; every other pair
//!   has 4 successors drawn without replacement from the non-absorbing states with
//!   Dirichlet(1,1,1,1) probabilities; the goal is the state that, once rewarded (`R(g, .) = 1`)
//!   and sent to the absorbing state, gives the smallest optimal `V*(0)`.
//! * SPIBB protocol (Laroche et al., 2019): successors from all states, no absorbing state; the
//!   goal `f` minimises `V*_f(0)` subject to `V*_f(0) > gamma^50`, is terminal (empty rows), and
//!   the reward is 1 on the transition into it.

use rand::seq::index::sample;
use rand::Rng;
use rand_distr::{Distribution, Gamma};

use crate::rl::tabular::baselines::policy_iteration;
use crate::rl::tabular::evaluation::rho;
use crate::rl::tabular::mdp::{uniform_policy, FiniteMdp};
use crate::rl::tabular::model::{Trajectory, Transition, UnseenPairs};
use crate::rl::tabular::TabularProblem;

/// Which generator to follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    Bopah,
    Spibb,
}

impl std::str::FromStr for Protocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "bopah" => Ok(Protocol::Bopah),
            "spibb" => Ok(Protocol::Spibb),
            other => Err(format!("unknown protocol '{other}' (expected bopah or spibb)")),
        }
    }
}

/// A generated MDP with its goal.
#[derive(Debug, Clone)]
pub struct RandomMdp {
    pub protocol: Protocol,
    /// The true MDP (expected reward per pair).
    pub mdp: FiniteMdp,
    pub goal: usize,
    /// The absorbing state (BOPAH protocol).
    pub absorbing: Option<usize>,
    /// `V*(0)` with each candidate as the goal (`NaN` for states that were not candidates).
    pub candidate_values: Vec<f64>,
}

impl RandomMdp {
    /// Logged data from this MDP as the algorithms take it, with the given reward model.
    pub fn problem<'a>(
        &'a self,
        reward: &'a [f64],
        behaviour_policy: &'a [f64],
        trajectories: &'a [Trajectory],
    ) -> TabularProblem<'a> {
        TabularProblem {
            states: self.mdp.states,
            actions: self.mdp.actions,
            gamma: self.mdp.gamma,
            initial_state: self.mdp.initial_state,
            reward,
            behaviour_policy,
            trajectories,
            unseen: self.unseen(),
        }
    }

    /// How the MLE model treats unseen pairs under this protocol.
    pub fn unseen(&self) -> UnseenPairs {
        self.absorbing.map_or(UnseenPairs::Terminal, UnseenPairs::Absorbing)
    }
}

/// Parameters of the generator.
#[derive(Debug, Clone, Copy)]
pub struct RandomMdpSpec {
    pub states: usize,
    pub actions: usize,
    pub gamma: f64,
    pub successors: usize,
    pub protocol: Protocol,
}

impl Default for RandomMdpSpec {
    fn default() -> Self {
        RandomMdpSpec {
            states: 50,
            actions: 4,
            gamma: 0.95,
            successors: 4,
            protocol: Protocol::Bopah,
        }
    }
}

fn dirichlet_ones(k: usize, rng: &mut impl Rng) -> Vec<f64> {
    let g = Gamma::new(1.0, 1.0).expect("valid gamma");
    let mut x: Vec<f64> = (0..k).map(|_| g.sample(rng)).collect();
    let sum: f64 = x.iter().sum();
    x.iter_mut().for_each(|v| *v /= sum);
    x
}

/// Dense `T[s][a][s']` with `successors` random successors per pair drawn from `0..pool`.
fn random_transitions(spec: &RandomMdpSpec, pool: usize, rng: &mut impl Rng) -> Vec<Vec<Vec<f64>>> {
    (0..spec.states)
        .map(|_| {
            (0..spec.actions)
                .map(|_| {
                    let mut row = vec![0.0; spec.states];
                    let picks = sample(rng, pool, spec.successors.min(pool));
                    let probs = dirichlet_ones(picks.len(), rng);
                    for (s2, p) in picks.iter().zip(probs) {
                        row[s2] = p;
                    }
                    row
                })
                .collect()
        })
        .collect()
}

fn optimal_value(mdp: &FiniteMdp) -> f64 {
    policy_iteration(mdp).1[mdp.initial_state]
}

/// Generate one random MDP.
pub fn generate(spec: &RandomMdpSpec, rng: &mut impl Rng) -> RandomMdp {
    let (ns, na) = (spec.states, spec.actions);
    match spec.protocol {
        Protocol::Bopah => {
            let z = ns - 1;
            let mut t = random_transitions(spec, ns - 1, rng);
            for a in 0..na {
                t[z][a] = vec![0.0; ns];
                t[z][a][z] = 1.0;
            }
            let with_goal = |g: usize| {
                let mut tg = t.clone();
                for a in 0..na {
                    tg[g][a] = vec![0.0; ns];
                    tg[g][a][z] = 1.0;
                }
                let mut r = vec![0.0; ns * na];
                r[g * na..(g + 1) * na].iter_mut().for_each(|x| *x = 1.0);
                FiniteMdp::from_dense(spec.gamma, 0, &tg, r)
            };
            let mut best = (usize::MAX, f64::INFINITY);
            let mut candidate_values = vec![f64::NAN; ns];
            for g in 0..z {
                let v = optimal_value(&with_goal(g));
                candidate_values[g] = v;
                if v < best.1 {
                    best = (g, v);
                }
            }
            RandomMdp {
                protocol: spec.protocol,
                mdp: with_goal(best.0),
                goal: best.0,
                absorbing: Some(z),
                candidate_values,
            }
        }
        Protocol::Spibb => {
            let t = random_transitions(spec, ns, rng);
            let with_goal = |f: usize| {
                let mut tf = t.clone();
                for a in 0..na {
                    tf[f][a] = vec![0.0; ns];
                }
                let r: Vec<f64> = (0..ns * na).map(|k| tf[k / na][k % na][f]).collect();
                FiniteMdp::from_dense(spec.gamma, 0, &tf, r)
            };
            let floor = spec.gamma.powi(50);
            let mut best = (usize::MAX, f64::INFINITY);
            let mut candidate_values = vec![f64::NAN; ns];
            for f in 1..ns {
                let v = optimal_value(&with_goal(f));
                candidate_values[f] = v;
                if v > floor && v < best.1 {
                    best = (f, v);
                }
            }
            if best.0 == usize::MAX {
                best.0 = ns - 1;
            }
            RandomMdp {
                protocol: spec.protocol,
                mdp: with_goal(best.0),
                goal: best.0,
                absorbing: None,
                candidate_values,
            }
        }
    }
}

/// `rho` of the optimal and of the uniform policy: the two ends the zeta-optimal behaviour and the
/// normalised performance are measured against.
#[derive(Debug, Clone, Copy)]
pub struct ReferenceValues {
    pub optimal: f64,
    pub uniform: f64,
}

/// The optimal policy, its `Q*`, and `rho(pi*)`, `rho(uniform)`.
pub fn reference_values(mdp: &FiniteMdp) -> (Vec<f64>, Vec<f64>, ReferenceValues) {
    let (pi, v, q) = policy_iteration(mdp);
    let uniform = rho(mdp, &uniform_policy(mdp.states, mdp.actions));
    (
        pi,
        q,
        ReferenceValues {
            optimal: v[mdp.initial_state],
            uniform,
        },
    )
}

fn softmax_rows(actions: usize, q: &[f64], temperature: f64) -> Vec<f64> {
    let mut pi = vec![0.0; q.len()];
    for (row, out) in q.chunks(actions).zip(pi.chunks_mut(actions)) {
        let max = row.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mut z = 0.0;
        for (o, &x) in out.iter_mut().zip(row) {
            *o = ((x - max) / (temperature + 1e-20)).exp();
            z += *o;
        }
        out.iter_mut().for_each(|o| *o /= z + 1e-20);
    }
    pi
}

/// The zeta-optimal behaviour policy of SPIBB's protocol (softmax stage, then perturbations).
pub fn zeta_optimal_behaviour(mdp: &FiniteMdp, zeta: f64, rng: &mut impl Rng) -> Vec<f64> {
    let na = mdp.actions;
    let (_, q_opt, b) = reference_values(mdp);
    let final_target = b.uniform + zeta * (b.optimal - b.uniform);
    let soft_target = b.uniform + (1.0 + zeta) / 2.0 * (b.optimal - b.uniform);
    let mut temperature = 1.0 / 2e6;
    let mut pi = softmax_rows(na, &q_opt, temperature);
    while rho(mdp, &pi) > soft_target && temperature < 1e12 {
        temperature /= 0.9;
        pi = softmax_rows(na, &q_opt, temperature);
    }
    let argmax: Vec<usize> = q_opt
        .chunks(na)
        .map(|r| (0..na).fold(0, |b, a| if r[a] > r[b] { a } else { b }))
        .collect();
    let mut guard = 0;
    while rho(mdp, &pi) > final_target && guard < 1_000_000 {
        guard += 1;
        let s = rng.gen_range(0..mdp.states);
        let row = &mut pi[s * na..(s + 1) * na];
        row[argmax[s]] *= 0.9;
        let z: f64 = row.iter().sum();
        row.iter_mut().for_each(|x| *x /= z);
    }
    pi
}

/// `mu = w pi* + (1 - w) uniform` (the behaviour of the paper's Figure 1 with `w = 0.7`).
pub fn mixed_behaviour(mdp: &FiniteMdp, weight_optimal: f64) -> Vec<f64> {
    let (pi, _, _) = reference_values(mdp);
    let u = 1.0 / mdp.actions as f64;
    pi.iter()
        .map(|p| weight_optimal * p + (1.0 - weight_optimal) * u)
        .collect()
}

fn draw(p: impl Iterator<Item = (usize, f64)>, rng: &mut impl Rng) -> Option<usize> {
    let x: f64 = rng.gen();
    let mut acc = 0.0;
    let mut last = None;
    for (i, pi) in p {
        if pi <= 0.0 {
            continue;
        }
        acc += pi;
        last = Some(i);
        if x < acc {
            return Some(i);
        }
    }
    last
}

/// Sample `episodes` trajectories of at most `horizon` steps from state `initial_state`.
/// An episode ends right after a step taken in the absorbing state (BOPAH protocol) or on
/// reaching a terminal state (SPIBB protocol).
pub fn sample_trajectories(
    env: &RandomMdp,
    behaviour: &[f64],
    episodes: usize,
    horizon: usize,
    rng: &mut impl Rng,
) -> Vec<Trajectory> {
    let mdp = &env.mdp;
    let na = mdp.actions;
    (0..episodes)
        .map(|_| {
            let mut traj = Vec::new();
            let mut s = mdp.initial_state;
            for _ in 0..horizon {
                let a = draw((0..na).map(|a| (a, behaviour[s * na + a])), rng).unwrap_or(0);
                let (next, prob) = mdp.row(s, a);
                let Some(s2) = draw(next.iter().copied().zip(prob.iter().copied()), rng) else {
                    break;
                };
                let reward = match env.protocol {
                    Protocol::Bopah => mdp.reward[s * na + a],
                    Protocol::Spibb => f64::from(u8::from(s2 == env.goal)),
                };
                traj.push(Transition {
                    state: s,
                    action: a,
                    reward,
                    next_state: s2,
                });
                if Some(s) == env.absorbing || (env.protocol == Protocol::Spibb && s2 == env.goal) {
                    break;
                }
                s = s2;
            }
            traj
        })
        .collect()
}
