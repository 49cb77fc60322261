"""The whole user path: Pendulum arrays -> upload -> an AC-BOPAH job followed with the progress
bar -> the served policy rolled out in Gymnasium's own Pendulum-v1, over HTTP and ONNX."""

from __future__ import annotations

import math

import numpy as np

from bopah_client.gym import evaluate
from pendulum_data import collect

STEPS = 300


def test_pendulum_arrays_to_ac_bopah_to_a_gymnasium_rollout(client, capsys):
    data = collect(episodes=30, seed=0)
    ds = client.upload_arrays(
        observations=data["observations"],
        actions=data["actions"],
        rewards=data["rewards"],
        terminals=data["terminals"],
        timeouts=data["timeouts"],
        name="pendulum",
    )
    assert (ds.info.kind, ds.info.observation_dim, ds.info.action_dim) == ("continuous", 3, 1)
    # No next_observations given: derived within episodes; every episode ends by a timeout, so
    # each last row has none and is left out.
    assert ds.info.transitions == 30 * 199
    assert ds.refresh().summary["dropped_rows"] == 30

    job = client.submit(
        ds,
        "ac-bopah",
        {
            "steps": STEPS,
            "environment": "pendulum-v1",
            "eval_interval": STEPS,
            "eval_episodes": 30,
            "max_action": 2.0,
            "checkpoint_interval": 0,
        },
        seed=0,
    )
    assert job.status == "queued"
    info = job.wait(progress=True)
    assert info.status == "succeeded" and info.progress.step == STEPS
    bar = capsys.readouterr().err
    assert f"{STEPS}/{STEPS}" in bar and "step" in bar, bar

    result = job.result()
    assert (result.kind, result.algorithm, result.policy_id) == ("continuous", "ac-bopah", info.policy_id)
    service = result.evaluations[-1]
    assert service.step == STEPS and service.episodes == 30

    policy = job.policy()
    assert (policy.kind, policy.info.observation_dim, policy.info.action_dim) == ("continuous", 3, 1)
    # One observation in, one action out; a batch in, a batch out.
    one = policy.act(data["observations"][0])
    assert one.shape == (1,) and abs(float(one[0])) <= 2.0
    assert policy.act(data["observations"][:5], mode="best-of-n").shape == (5, 1)

    mine = evaluate("Pendulum-v1", policy, episodes=30, seed=10_000, backend="http")
    assert len(mine.returns) == 30
    se = math.hypot(mine.std_error, service.mean_action_std_error)
    assert abs(mine.mean - service.mean_action_return) < 3 * se, (mine.mean, service)

    # The ONNX model answers as the service does, to float32 rounding, on 1,000 random
    # observations: the mean action, and the pre-tanh Gaussian of mode distribution.
    rng = np.random.default_rng(7)
    batch = np.column_stack([rng.uniform(-1, 1, 1000), rng.uniform(-1, 1, 1000), rng.uniform(-8, 8, 1000)])
    served = policy.act_raw(batch, mode="distribution")
    session = policy.onnx_session()
    out = session.run(batch.astype(np.float32))
    assert out["action"].shape == (1000, 1)
    assert np.max(np.abs(out["action"] - np.asarray(served["actions"]))) < 1e-5
    assert np.max(np.abs(out["mean"] - np.asarray(served["mean"]))) < 1e-5
    assert np.max(np.abs(np.exp(out["log_std"]) - np.asarray(served["std"]))) < 1e-5
    assert np.max(np.abs(session.act(batch[:50]) - policy.act(batch[:50]))) < 1e-5
    # With noise, the graph is the reparameterised draw max_action tanh(mean + std eps).
    eps = rng.standard_normal((1000, 1))
    drawn = session.run(batch.astype(np.float32), eps)["action"]
    expected = 2.0 * np.tanh(np.asarray(served["mean"]) + np.asarray(served["std"]) * eps)
    assert np.max(np.abs(drawn - expected)) < 1e-5
    through_onnx = evaluate("Pendulum-v1", policy, episodes=10, seed=10_000, backend="onnx")
    se = math.hypot(through_onnx.std_error, mine.std_error)
    assert abs(through_onnx.mean - mine.mean) < 3 * se
