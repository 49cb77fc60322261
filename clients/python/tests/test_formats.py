"""Uploads from the forms data come in: D4RL dicts, pandas DataFrames and Minari datasets, each
checked against what the service stored and answers."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest

from bopah_client.formats import parse_npz
from pendulum_data import collect


def test_d4rl_qlearning_and_raw_dicts_upload_as_they_come(client):
    data = collect(episodes=3, seed=1)
    n = len(data["rewards"])
    # qlearning_dataset: next_observations, no timeouts.
    q = {k: data[k] for k in ("observations", "actions", "rewards", "terminals", "next_observations")}
    ds = client.upload_d4rl(q, name="qlearning")
    assert ds.info.transitions == n and ds.refresh().summary["dropped_rows"] == 0
    stored = parse_npz(ds.download())
    np.testing.assert_array_equal(stored["next_observations"], data["next_observations"])
    assert "timeouts" not in stored
    # env.get_dataset(): timeouts, no next_observations; each timeout row is left out.
    raw = {k: data[k] for k in ("observations", "actions", "rewards", "terminals", "timeouts")}
    ds = client.upload_d4rl(raw, name="raw")
    assert ds.info.transitions == n - 3 and ds.refresh().summary["dropped_rows"] == 3
    with pytest.raises(ValueError, match="rewards"):
        client.upload_d4rl({"observations": data["observations"], "actions": data["actions"], "terminals": data["terminals"]})


def chain_rows(episodes: int, seed: int):
    """A 5-state chain: action 1 moves right (reward 1 at the end), action 0 stays."""
    rng = np.random.default_rng(seed)
    rows = []
    for e in range(episodes):
        s = 0
        for t in range(8):
            a = int(rng.random() < 0.6)
            s2 = min(s + a, 4)
            rows.append(
                {"episode": e, "step": t, "state": s, "action": a, "reward": float(s2 == 4 and s != 4),
                 "next_state": s2, "terminal": s2 == 4, "timeout": t == 7 and s2 != 4}
            )
            s = s2
            if s == 4:
                break
    return rows


def test_tabular_dataframe_to_a_policy_and_its_onnx_table(client):
    rows = chain_rows(40, seed=2)
    df = pd.DataFrame(rows)
    ds = client.upload_tabular(df, name="chain")
    assert (ds.info.kind, ds.info.states, ds.info.actions, ds.info.transitions) == ("tabular", 5, 2, len(rows))
    assert (ds.info.episodes) == 40
    # The stored upload is the rows as the client wrote them.
    stored = [__import__("json").loads(l) for l in ds.download().decode().splitlines()]
    assert stored == rows

    job = client.submit(ds, "basic-rl", {"gamma": 0.9}, seed=3)
    job.wait()
    policy = job.policy()
    table = np.asarray(policy.download()["probabilities"])
    assert table.shape == (5, 2)
    greedy = policy.act(np.arange(5))
    np.testing.assert_array_equal(greedy, table.argmax(axis=1))
    assert policy.act(2) == int(table[2].argmax())
    onnx = policy.onnx_session()
    np.testing.assert_array_equal(onnx.probabilities(np.arange(5)), table)
    np.testing.assert_array_equal(onnx.act(np.arange(5)), greedy)


def test_minari_dataset_converts_episode_by_episode(client, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    import gymnasium as gym
    import minari
    from minari import DataCollector

    env = DataCollector(gym.make("Pendulum-v1"))
    lengths = []
    for ep in range(3):
        env.reset(seed=ep)
        n = 0
        while True:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            n += 1
            if terminated or truncated:
                break
        lengths.append(n)
    dataset = env.create_dataset(dataset_id="test/pendulum-random-v0", algorithm_name="random")
    ds = client.upload_minari(dataset)
    assert ds.info.name == "test/pendulum-random-v0"
    assert (ds.info.episodes, ds.info.transitions) == (3, sum(lengths))
    stored = parse_npz(ds.download())
    episodes = list(dataset.iterate_episodes())
    np.testing.assert_array_equal(stored["observations"], np.concatenate([e.observations[:-1] for e in episodes]).astype(np.float32))
    np.testing.assert_array_equal(stored["next_observations"], np.concatenate([e.observations[1:] for e in episodes]).astype(np.float32))
    np.testing.assert_array_equal(stored["timeouts"], np.concatenate([e.truncations for e in episodes]))
    np.testing.assert_array_equal(stored["terminals"], np.concatenate([e.terminations for e in episodes]))
    # By id, loaded through minari itself.
    again = client.upload_minari("test/pendulum-random-v0")
    assert again.info.sha256 == ds.info.sha256
