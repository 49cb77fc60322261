"""Logged Pendulum-v1 episodes from a noisy energy-shaping controller (a mediocre behaviour
policy), collected with Gymnasium itself."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


def collect(episodes: int, seed: int):
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(seed)
    obs_l, act_l, rew_l, term_l, trunc_l, next_l = [], [], [], [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + i)
        done = False
        while not done:
            cos, sin, thdot = obs
            u = np.clip(-2.0 * sin - 0.5 * thdot + rng.normal(0.0, 1.0), -2.0, 2.0)
            action = np.array([u], dtype=np.float32)
            nxt, r, terminated, truncated, _ = env.step(action)
            obs_l.append(obs)
            act_l.append(action)
            rew_l.append(r)
            term_l.append(terminated)
            trunc_l.append(truncated)
            next_l.append(nxt)
            obs, done = nxt, terminated or truncated
    return {
        "observations": np.asarray(obs_l, dtype=np.float32),
        "actions": np.asarray(act_l, dtype=np.float32),
        "rewards": np.asarray(rew_l, dtype=np.float32),
        "terminals": np.asarray(term_l),
        "timeouts": np.asarray(trunc_l),
        "next_observations": np.asarray(next_l, dtype=np.float32),
    }
