"""Roll a served policy out in a Gymnasium environment, over HTTP or through its ONNX model."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import numpy as np


@dataclass(frozen=True)
class Returns:
    """Undiscounted episode returns, with their mean and standard error."""

    returns: np.ndarray
    mean: float
    std_error: float


def evaluate(env: Any, policy: Any, episodes: int = 10, seed: int = 0, backend: str = "http", mode: Optional[str] = None) -> Returns:
    """Run ``episodes`` episodes, episode ``i`` from ``env.reset(seed=seed + i)``.

    ``env`` is a Gymnasium environment or its id. ``backend="http"`` asks the service for each
    action (``mode``: the policy's act mode, default ``mean`` / ``greedy``); ``backend="onnx"``
    downloads the policy's ONNX model once and acts with onnxruntime (its mean or greedy
    action only)."""
    import gymnasium

    if episodes < 1:
        raise ValueError("episodes must be at least 1")
    if isinstance(env, str):
        env = gymnasium.make(env)
    if backend == "http":
        act = lambda obs: policy.act(obs, mode=mode)  # noqa: E731
    elif backend == "onnx":
        if mode not in (None, "mean", "greedy"):
            raise ValueError(f"backend onnx computes the mean (greedy) action only, not mode {mode!r}")
        session = policy.onnx_session()
        act = session.act
    else:
        raise ValueError(f"backend must be 'http' or 'onnx', not {backend!r}")
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    r = np.asarray(returns)
    se = float(r.std(ddof=1) / np.sqrt(len(r))) if len(r) > 1 else 0.0
    return Returns(returns=r, mean=float(r.mean()), std_error=se)
