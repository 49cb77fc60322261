"""The README's Python walk-through runs as written (against the test server), and so does the
client's own README example, with its arrays filled in."""

from __future__ import annotations

import re

import numpy as np

from conftest import REPO


def python_blocks(path):
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


def test_the_readme_python_walk_through_runs_as_written(server, tmp_path, monkeypatch, capsys):
    (block,) = python_blocks(REPO / "README.md")
    assert "http://localhost:8080" in block
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(block.replace("http://localhost:8080", server), "README.md", "exec"), namespace)
    assert namespace["job"].status == "succeeded"
    assert len(namespace["job"].result().alpha["values"]) == 3
    assert (tmp_path / "policy.onnx").stat().st_size > 0


def test_the_client_readme_example_runs(server, tmp_path, monkeypatch):
    from pendulum_data import collect

    (block,) = python_blocks(REPO / "clients" / "python" / "README.md")
    d = collect(episodes=5, seed=4)
    monkeypatch.chdir(tmp_path)
    namespace = {"obs": d["observations"], "act": d["actions"], "rew": d["rewards"], "term": d["terminals"], "trunc": d["timeouts"]}
    for literal in ("http://127.0.0.1:8080", '"steps": 100_000', "episodes=30"):
        assert literal in block, f"the example no longer has {literal}: update this test"
    block = block.replace("http://127.0.0.1:8080", server).replace('"steps": 100_000', '"steps": 30, "eval_interval": 30, "eval_episodes": 2, "validation_fraction": 0.4')
    block = block.replace("episodes=30", "episodes=2")
    exec(compile(block, "clients/python/README.md", "exec"), namespace)
    assert np.isfinite(namespace["r"].mean)
