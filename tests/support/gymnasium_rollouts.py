"""Roll Gymnasium's own MuJoCo environments out from given states under given actions.

    python gymnasium_rollouts.py IN.json OUT.json

IN: {"env": "Hopper-v4", "cases": [{"qpos": [...], "qvel": [...], "actions": [[...], ...]}]}
OUT: {"observation_dim": n, "action_dim": m, "cases": [{"initial": [...], "observations":
[[...], ...], "rewards": [...], "terminated": [...]}]}

Each case: env.reset(seed=0) (mj_resetData and Gymnasium's reset noise), then set_state(qpos,
qvel), then env.step for every action, never resetting (the unwrapped environment, so no time
limit; steps after a termination go on from the physics as it is). The Rust tests of the `mujoco`
feature compare their own environments with this, number for number.
"""
import json
import sys

import gymnasium as gym
import numpy as np


def main(path_in, path_out):
    with open(path_in) as f:
        spec = json.load(f)
    env = gym.make(spec["env"]).unwrapped
    out = {
        "observation_dim": int(env.observation_space.shape[0]),
        "action_dim": int(env.action_space.shape[0]),
        "cases": [],
    }
    for case in spec["cases"]:
        env.reset(seed=0)
        env.set_state(np.array(case["qpos"], dtype=np.float64), np.array(case["qvel"], dtype=np.float64))
        result = {"initial": env._get_obs().tolist(), "observations": [], "rewards": [], "terminated": []}
        for action in case["actions"]:
            obs, reward, terminated, _, _ = env.step(np.array(action, dtype=np.float64))
            result["observations"].append(obs.tolist())
            result["rewards"].append(float(reward))
            result["terminated"].append(bool(terminated))
        out["cases"].append(result)
    with open(path_out, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
