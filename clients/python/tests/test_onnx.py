"""Every continuous algorithm's policy exports to ONNX, and onnxruntime's mean action (zero
noise) equals the service's `mode: "mean"` on 1,000 random observations within 1e-5."""

from __future__ import annotations

import numpy as np
import pytest

from pendulum_data import collect


@pytest.fixture(scope="module")
def dataset(server):
    from bopah_client import Client

    data = collect(episodes=6, seed=9)
    with Client(server) as c:
        yield c.upload_d4rl(data, name="onnx-export")


@pytest.mark.parametrize("algorithm", ["ac-bopah", "ac-bopah-single", "klac", "bc", "vae-bc", "bcq", "bear"])
def test_the_onnx_mean_action_is_the_served_one(client, dataset, algorithm):
    job = client.submit(dataset.id, algorithm, {"steps": 40, "checkpoint_interval": 0, "validation_fraction": 0.5}, seed=1)
    job.wait()
    policy = job.policy()
    session = policy.onnx_session()
    rng = np.random.default_rng(3)
    batch = np.column_stack([rng.uniform(-1, 1, 1000), rng.uniform(-1, 1, 1000), rng.uniform(-8, 8, 1000)])
    onnx = session.act(batch)
    served = policy.act(batch, mode="mean")
    assert onnx.shape == served.shape == (1000, 1)
    assert np.max(np.abs(onnx - served)) < 1e-5
    decoder = algorithm in ("vae-bc", "bcq")
    assert ("mean" in session.outputs) == (not decoder)
    # A draw stays in the action range.
    assert np.all(np.abs(session.sample(batch, rng)) <= 2.0 + 1e-6)
