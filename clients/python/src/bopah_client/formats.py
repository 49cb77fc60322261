"""Logged data into the service's upload formats: arrays into NPZ (as ``np.savez`` writes it),
tabular rows into JSON lines, and Minari datasets episode by episode.

What a Minari dataset keeps: ``observations`` (the first T of each episode's T + 1, and the
last T as ``next_observations``), ``actions``, ``rewards``, ``terminations`` as ``terminals``
and ``truncations`` as ``timeouts``. An episode that ends with neither flag (a collector stopped
mid-episode) ends with a timeout, so that episodes stay apart. ``infos``, episode ids and the
dataset's metadata are not uploaded (the upload's ``name`` is the Minari id).
"""

from __future__ import annotations

import io
import json
import math
from typing import Any, Dict, Iterable, List, Mapping, Tuple

import numpy as np

D4RL_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations")


def _array(name: str, value: Any, dtype: Any) -> np.ndarray:
    try:
        return np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: not an array of {np.dtype(dtype).name} ({e})") from None


def npz_bytes(
    observations: Any,
    actions: Any,
    rewards: Any,
    terminals: Any,
    timeouts: Any = None,
    next_observations: Any = None,
    compressed: bool = True,
) -> bytes:
    """The arrays as an NPZ file. Shapes and values are checked by the service, which names
    the array and row at fault; here they are only made arrays (observations and actions 2-D)."""
    arrays: Dict[str, np.ndarray] = {
        "observations": _array("observations", observations, np.float32),
        "actions": _array("actions", actions, np.float32),
        "rewards": _array("rewards", rewards, np.float32).reshape(-1),
        "terminals": _array("terminals", terminals, bool).reshape(-1),
    }
    for name in ("observations", "actions"):
        if arrays[name].ndim == 1:
            arrays[name] = arrays[name].reshape(-1, 1)
    if timeouts is not None:
        arrays["timeouts"] = _array("timeouts", timeouts, bool).reshape(-1)
    if next_observations is not None:
        nxt = _array("next_observations", next_observations, np.float32)
        arrays["next_observations"] = nxt.reshape(-1, 1) if nxt.ndim == 1 else nxt
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, **arrays)
    return buffer.getvalue()


def d4rl_arrays(data: Mapping[str, Any]) -> Dict[str, Any]:
    """The arrays of a D4RL dict (``env.get_dataset()`` or ``d4rl.qlearning_dataset(env)``):
    the keys the service reads; ``timeouts`` and ``next_observations`` may be missing."""
    missing = [k for k in ("observations", "actions", "rewards", "terminals") if k not in data]
    if missing:
        raise ValueError(f"a D4RL dict needs {', '.join(missing)}")
    return {k: data[k] for k in D4RL_KEYS if k in data}


_INTEGER = ("episode", "step", "state", "action", "next_state")
_FLAG = ("terminal", "timeout")


def _plain(name: str, value: Any) -> Any:
    """A numpy or pandas scalar as the JSON value the service expects."""
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if name in _FLAG:
        if isinstance(value, (int, np.integer)) and value in (0, 1):
            return bool(value)
        return value
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if name in _INTEGER and v.is_integer():
            return int(v)
        if not math.isfinite(v):
            # JSON has no NaN: send it as a string, which the service refuses by field and row.
            return str(v)
        return v
    return value


def tabular_rows(rows: Any) -> List[Dict[str, Any]]:
    """Rows from a list of mappings or a pandas DataFrame (its columns named as the fields:
    episode, step, state, action, reward, next_state, terminal, and optionally timeout and
    behaviour_prob). Missing optional values (NaN in a DataFrame) are left out."""
    if hasattr(rows, "to_dict") and hasattr(rows, "columns"):
        records = rows.to_dict("records")
    else:
        records = list(rows)
    out = []
    for i, r in enumerate(records):
        if not isinstance(r, Mapping):
            raise ValueError(f"row {i}: expected a mapping of field to value, got {type(r).__name__}")
        row = {}
        for k, v in r.items():
            if k in ("step", "timeout", "behaviour_prob") and v is None:
                continue
            if k in ("step", "timeout", "behaviour_prob") and isinstance(v, float) and math.isnan(v):
                continue
            row[str(k)] = _plain(str(k), v)
        out.append(row)
    return out


def jsonl_bytes(rows: Iterable[Mapping[str, Any]]) -> bytes:
    return "".join(json.dumps(r, allow_nan=False) + "\n" for r in rows).encode()


def minari_episodes(dataset: Any) -> Tuple[str, Any]:
    """A Minari dataset as ``("continuous", arrays)`` or ``("tabular", rows)``: Box
    observations and actions give NPZ arrays, Discrete ones tabular rows."""
    import gymnasium.spaces as spaces

    obs_space, act_space = dataset.observation_space, dataset.action_space
    continuous = isinstance(obs_space, spaces.Box) and isinstance(act_space, spaces.Box)
    tabular = isinstance(obs_space, spaces.Discrete) and isinstance(act_space, spaces.Discrete)
    if not (continuous or tabular):
        raise ValueError(
            f"Minari spaces {type(obs_space).__name__} x {type(act_space).__name__}: only Box x Box "
            "(continuous) and Discrete x Discrete (tabular) can be uploaded"
        )
    obs, act, rew, term, trunc, nxt = [], [], [], [], [], []
    rows: List[Dict[str, Any]] = []
    for n, episode in enumerate(dataset.iterate_episodes()):
        o = np.asarray(episode.observations)
        t = len(episode.actions)
        if t == 0:
            continue
        terminations = np.asarray(episode.terminations, dtype=bool).copy()
        truncations = np.asarray(episode.truncations, dtype=bool).copy()
        if not (terminations[-1] or truncations[-1]):
            truncations[-1] = True
        if continuous:
            obs.append(o[:t].reshape(t, -1))
            nxt.append(o[1 : t + 1].reshape(t, -1))
            act.append(np.asarray(episode.actions).reshape(t, -1))
            rew.append(np.asarray(episode.rewards).reshape(t))
            term.append(terminations)
            trunc.append(truncations)
        else:
            for s in range(t):
                rows.append(
                    {
                        "episode": n,
                        "step": s,
                        "state": int(o[s]),
                        "action": int(episode.actions[s]),
                        "reward": float(episode.rewards[s]),
                        "next_state": int(o[s + 1]),
                        "terminal": bool(terminations[s]),
                        "timeout": bool(truncations[s]),
                    }
                )
    if tabular:
        return "tabular", rows
    if not obs:
        raise ValueError("the Minari dataset has no steps")
    return "continuous", {
        "observations": np.concatenate(obs),
        "actions": np.concatenate(act),
        "rewards": np.concatenate(rew),
        "terminals": np.concatenate(term),
        "timeouts": np.concatenate(trunc),
        "next_observations": np.concatenate(nxt),
    }


def as_batch(x: Any, dims: int) -> Tuple[np.ndarray, bool]:
    """``x`` as a batch of ``dims``-dimensional rows, and whether it was a single row."""
    a = np.asarray(x)
    if a.ndim == dims - 1:
        return a.reshape((1,) + a.shape), True
    return a, False


def parse_npz(content: bytes) -> Dict[str, np.ndarray]:
    with np.load(io.BytesIO(content), allow_pickle=False) as f:
        return {k: f[k] for k in f.files}
