//! The MuJoCo environments (feature `mujoco`) against Gymnasium itself: for each of Hopper-v4,
//! Walker2d-v4 and HalfCheetah-v4, 20 start states of the reset distribution and 1,000 uniform
//! random actions from each are rolled out here and by `support/gymnasium_rollouts.py` in Gymnasium's
//! own environment; every observation, reward and termination flag must agree within 1e-9.
//!
//! Needs `BOPAH_MUJOCO_ASSETS` (Gymnasium's `envs/mujoco/assets` folder) and
//! `BOPAH_GYMNASIUM_PYTHON` (a Python with `gymnasium[mujoco]`); `scripts/mujoco.sh` makes both.
#![cfg(feature = "mujoco")]

use std::path::PathBuf;
use std::process::Command;

use bopah::rl::envs::environment::Environment;
use bopah::rl::envs::mujoco::{MujocoEnv, MujocoTask};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

const STARTS: usize = 20;
const STEPS: usize = 1000;
const TOLERANCE: f64 = 1e-9;

fn required(var: &str) -> String {
    std::env::var(var).unwrap_or_else(|_| panic!("{var} is not set: run the MuJoCo tests through scripts/mujoco.sh"))
}

fn environment(task: MujocoTask) -> MujocoEnv {
    let path = PathBuf::from(required("BOPAH_MUJOCO_ASSETS")).join(task.rules().model_file);
    let xml = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    MujocoEnv::new(task, &xml).unwrap()
}

/// Gymnasium's rollouts of `cases` (start states and actions).
fn gymnasium(task: MujocoTask, cases: &[Value]) -> Value {
    let dir = std::env::temp_dir().join(format!("bopah-mujoco-{}-{}", std::process::id(), task.as_str()));
    std::fs::create_dir_all(&dir).unwrap();
    let (input, output) = (dir.join("in.json"), dir.join("out.json"));
    std::fs::write(
        &input,
        json!({ "env": task.gymnasium_id(), "cases": cases }).to_string(),
    )
    .unwrap();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/support/gymnasium_rollouts.py");
    let status = Command::new(required("BOPAH_GYMNASIUM_PYTHON"))
        .arg(&script)
        .arg(&input)
        .arg(&output)
        .status()
        .unwrap();
    assert!(status.success(), "{} failed: {status}", script.display());
    let result = serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    result
}

fn max_difference(ours: &[f64], theirs: &Value) -> f64 {
    let theirs = theirs.as_array().unwrap();
    assert_eq!(ours.len(), theirs.len(), "lengths");
    ours.iter()
        .zip(theirs)
        .map(|(a, b)| (a - b.as_f64().unwrap()).abs())
        .fold(0.0, f64::max)
}

fn agrees_with_gymnasium(task: MujocoTask, expected_dims: (usize, usize)) {
    let mut env = environment(task);
    assert_eq!((env.observation_dim(), env.action_dim()), expected_dims);
    let mut rng = ChaCha8Rng::seed_from_u64(task as u64);
    let mut cases = Vec::new();
    let mut ours = Vec::new();
    for _ in 0..STARTS {
        let (qpos, qvel) = env.start_state(&mut rng);
        let initial = env.set_state(&qpos, &qvel);
        let actions: Vec<Vec<f64>> = (0..STEPS)
            .map(|_| (0..env.action_dim()).map(|_| rng.gen_range(-1.0..1.0)).collect())
            .collect();
        let steps: Vec<_> = actions.iter().map(|a| env.step(a)).collect();
        assert!(
            steps[..STEPS - 1].iter().all(|s| !s.timeout) && steps[STEPS - 1].timeout,
            "1,000-step limit"
        );
        cases.push(json!({ "qpos": qpos, "qvel": qvel, "actions": actions }));
        ours.push((initial, steps));
    }
    let theirs = gymnasium(task, &cases);
    assert_eq!(theirs["observation_dim"], expected_dims.0);
    assert_eq!(theirs["action_dim"], expected_dims.1);
    let (mut worst_obs, mut worst_reward, mut terminations) = (0.0f64, 0.0f64, 0);
    for ((initial, steps), case) in ours.iter().zip(theirs["cases"].as_array().unwrap()) {
        worst_obs = worst_obs.max(max_difference(initial, &case["initial"]));
        for (t, step) in steps.iter().enumerate() {
            worst_obs = worst_obs.max(max_difference(&step.observation, &case["observations"][t]));
            worst_reward = worst_reward.max((step.reward - case["rewards"][t].as_f64().unwrap()).abs());
            assert_eq!(
                step.terminal,
                case["terminated"][t].as_bool().unwrap(),
                "{task:?} step {t}: terminated"
            );
            terminations += usize::from(step.terminal);
        }
    }
    eprintln!("{task:?}: max |obs difference| {worst_obs:e}, max |reward difference| {worst_reward:e}, {terminations} terminal steps");
    assert!(worst_obs <= TOLERANCE, "{task:?}: observations differ by {worst_obs:e}");
    assert!(
        worst_reward <= TOLERANCE,
        "{task:?}: rewards differ by {worst_reward:e}"
    );
}

#[test]
fn hopper_v4_agrees_with_gymnasium() {
    agrees_with_gymnasium(MujocoTask::HopperV4, (11, 3));
}

#[test]
fn walker2d_v4_agrees_with_gymnasium() {
    agrees_with_gymnasium(MujocoTask::Walker2dV4, (17, 6));
}

#[test]
fn halfcheetah_v4_agrees_with_gymnasium() {
    agrees_with_gymnasium(MujocoTask::HalfCheetahV4, (17, 6));
}

#[test]
fn hopper_v5_agrees_with_gymnasium() {
    agrees_with_gymnasium(MujocoTask::HopperV5, (11, 3));
}

#[test]
fn walker2d_v5_agrees_with_gymnasium() {
    agrees_with_gymnasium(MujocoTask::Walker2dV5, (17, 6));
}

#[test]
fn halfcheetah_v5_agrees_with_gymnasium() {
    agrees_with_gymnasium(MujocoTask::HalfCheetahV5, (17, 6));
}

/// The v5 rule on the healthy reward shows after a fall: where v4 still pays it, v5 does not,
/// on the same physics (Walker2d-v5's own model aside, Hopper-v4 and -v5 step alike).
#[test]
fn v5_stops_paying_the_healthy_reward_once_unhealthy() {
    let (mut v4, mut v5) = (environment(MujocoTask::HopperV4), environment(MujocoTask::HopperV5));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (qpos, qvel) = v4.start_state(&mut rng);
    v4.set_state(&qpos, &qvel);
    v5.set_state(&qpos, &qvel);
    let mut unhealthy = 0;
    for _ in 0..200 {
        let a: Vec<f64> = (0..3).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let (s4, s5) = (v4.step(&a), v5.step(&a));
        assert_eq!((s4.observation.clone(), s4.terminal), (s5.observation, s5.terminal));
        let gap = s4.reward - s5.reward;
        let expected = if s4.terminal { 1.0 } else { 0.0 };
        assert!(
            (gap - expected).abs() < 1e-9,
            "v4 - v5 = {gap}, terminal {}",
            s4.terminal
        );
        unhealthy += usize::from(s4.terminal);
    }
    assert!(unhealthy > 0, "random actions make the hopper fall");
}

/// The reset rule: positions within the noise scale of the default pose, and velocities so too
/// for Hopper (uniform), while HalfCheetah's are Gaussian (some beyond one scale).
#[test]
fn start_states_follow_the_reset_noise_rules() {
    for task in MujocoTask::ALL {
        let env = environment(task);
        let scale = task.rules().reset_noise_scale;
        let default_pose = env.qpos().to_vec();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let draws: Vec<_> = (0..200).map(|_| env.start_state(&mut rng)).collect();
        for (qpos, _) in &draws {
            assert!(qpos.iter().zip(&default_pose).all(|(q, q0)| (q - q0).abs() <= scale));
        }
        let velocities: Vec<f64> = draws.iter().flat_map(|(_, qvel)| qvel.iter().copied()).collect();
        let beyond = velocities.iter().filter(|v| v.abs() > scale).count() as f64;
        match task.rules().velocity_noise {
            bopah::rl::envs::mujoco::VelocityNoise::Uniform => assert_eq!(beyond, 0.0, "{task:?}"),
            // P(|z| > 1) = 0.3173 per coordinate: within 5 binomial standard deviations.
            bopah::rl::envs::mujoco::VelocityNoise::Normal => {
                let (n, p) = (velocities.len() as f64, 0.3173);
                let sd = (n * p * (1.0 - p)).sqrt();
                assert!(
                    (beyond - n * p).abs() < 5.0 * sd,
                    "{task:?}: {beyond} of {n} beyond one scale"
                );
            }
        }
    }
}

/// Issue 16's check of the served policy: a `bopah serve` process trains AC-BOPAH on Hopper
/// data (a short SAC's, from `bench mujoco-data`) through the Python client, which then rolls
/// the served policy out in Gymnasium's own Hopper-v4 (`support/served_policy_rollouts.py`).
/// The policy file gives the served actions exactly, and this crate's evaluation of it (the
/// same mean action, its own start states) agrees with Gymnasium's return within three
/// standard errors of the difference.
#[cfg(feature = "bench")]
#[test]
fn the_served_policy_returns_in_gymnasium_what_the_project_evaluates() {
    use bopah::data::continuous_policy_file::ContinuousPolicyFile;
    use bopah::training::continuous::evaluate_in;
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_bopah");
    let data = dir.path().join("hopper.npz");
    let made = Command::new(bin)
        .args([
            "bench",
            "mujoco-data",
            "--env",
            "hopper-v4",
            "--episodes",
            "40",
            "--behaviour-steps",
            "3000",
        ])
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let log = std::fs::File::create(dir.path().join("server.log")).unwrap();
    let mut server = Command::new(bin)
        .args([
            "serve",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--workers",
            "1",
            "--data-dir",
        ])
        .arg(dir.path().join("data"))
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(started.elapsed().as_secs() < 30, "bopah serve did not start");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let (input, output, policy_path) = (
        dir.path().join("in.json"),
        dir.path().join("out.json"),
        dir.path().join("policy.json"),
    );
    let episodes = 30;
    std::fs::write(
        &input,
        json!({
            "url": format!("http://127.0.0.1:{port}"), "data": data, "env": "Hopper-v4",
            "algorithm": "ac-bopah", "params": {"steps": 400}, "episodes": episodes, "seed": 0,
            "policy_out": policy_path,
        })
        .to_string(),
    )
    .unwrap();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/support/served_policy_rollouts.py");
    let client = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("clients/python/src");
    let status = Command::new(required("BOPAH_GYMNASIUM_PYTHON"))
        .arg(&script)
        .arg(&input)
        .arg(&output)
        .env("PYTHONPATH", &client)
        .status()
        .unwrap();
    server.kill().unwrap();
    server.wait().unwrap();
    assert!(status.success(), "{} failed: {status}", script.display());
    let gym: Value = serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();
    let file: ContinuousPolicyFile = serde_json::from_str(&std::fs::read_to_string(&policy_path).unwrap()).unwrap();
    let policy = file.policy().expect("a servable policy file");
    // The file's policy is the served one: its mean actions are the service's answers.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for (obs, served) in gym["observations"]
        .as_array()
        .unwrap()
        .iter()
        .zip(gym["actions"].as_array().unwrap())
    {
        let obs: Vec<f32> = obs
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        let ours: Vec<f64> = policy.mean_action(&obs, &mut rng).into_iter().map(f64::from).collect();
        assert!(max_difference(&ours, served) < 1e-6, "{ours:?} against {served}");
    }
    let returns: Vec<f64> = gym["returns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_f64().unwrap())
        .collect();
    assert_eq!(returns.len(), episodes);
    let ours = evaluate_in(&policy, &mut environment(MujocoTask::HopperV4), episodes, &mut rng).mean_action;
    let (theirs, theirs_se) = (gym["mean"].as_f64().unwrap(), gym["std_error"].as_f64().unwrap());
    assert!(
        ours.std_error > 0.0 && theirs_se > 0.0,
        "returns that vary: {returns:?}"
    );
    let se = (ours.std_error.powi(2) + theirs_se.powi(2)).sqrt();
    assert!(
        (ours.mean - theirs).abs() <= 3.0 * se,
        "ours {:.2} ± {:.2}, Gymnasium's {theirs:.2} ± {theirs_se:.2}",
        ours.mean,
        ours.std_error
    );
    eprintln!(
        "served AC-BOPAH on Hopper-v4, {episodes} episodes: ours {:.2} ± {:.2}, Gymnasium's {theirs:.2} ± {theirs_se:.2}",
        ours.mean, ours.std_error
    );
}
