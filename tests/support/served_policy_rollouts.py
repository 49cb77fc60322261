"""Train a policy on a running bopah service through the Python client, then roll the served
policy out in Gymnasium's own MuJoCo environment.

    python served_policy_rollouts.py IN.json OUT.json

IN: {"url": ..., "data": "DATA.npz", "env": "Hopper-v4", "algorithm": "ac-bopah", "params": {...},
"episodes": n, "seed": s, "policy_out": "POLICY.json"}
OUT: {"policy_id": ..., "returns": [...], "mean": m, "std_error": se, "observations": [[...], ...],
"actions": [[...], ...]}

The data are uploaded as a D4RL file (`upload_d4rl`), the job waited for, its policy file saved
to `policy_out`, and the policy evaluated by `bopah_client.gym.evaluate` over HTTP (mean action,
episode i from `env.reset(seed=seed + i)`). `observations` are the first observation of each
episode, and `actions` what the service answered for them, for the caller to check the file
against the service.
"""
import json
import sys

import gymnasium as gym
import numpy as np

from bopah_client import Client
from bopah_client.gym import evaluate


def main(path_in, path_out):
    with open(path_in) as f:
        spec = json.load(f)
    client = Client(spec["url"])
    with np.load(spec["data"]) as f:
        data = {k: f[k] for k in f.files}
    dataset = client.upload_d4rl(data, name="hopper-behaviour")
    job = client.submit(dataset, spec["algorithm"], spec["params"], seed=spec["seed"])
    job.wait(timeout=600)
    policy = job.policy()
    with open(spec["policy_out"], "w") as f:
        json.dump(policy.download(), f)
    env = gym.make(spec["env"])
    result = evaluate(env, policy, episodes=spec["episodes"], seed=spec["seed"])
    starts = np.asarray([env.reset(seed=spec["seed"] + i)[0] for i in range(spec["episodes"])])
    actions = policy.act(starts)
    out = {
        "policy_id": policy.id,
        "returns": result.returns.tolist(),
        "mean": result.mean,
        "std_error": result.std_error,
        "observations": starts.tolist(),
        "actions": np.asarray(actions, dtype=np.float64).tolist(),
    }
    with open(path_out, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
