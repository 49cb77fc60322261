"""The client's costs, measured side by side against a real `bopah serve`:

1. ``act`` overhead per call: ``Policy.act`` on one observation against the same request sent
   with raw httpx on the same connection pool, in alternating rounds; the median of each and
   their ratio (target: at most 1.2x).
2. Upload from numpy arrays: ``upload_arrays`` of N transitions, end to end (NPZ written,
   sent, parsed, validated, stored), in transitions per second (target: at least 300k/s).

    python clients/python/bench/bench_client.py [--bin target/release/bopah] [--rows 1000000]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from bopah_client import Client

REPO = Path(__file__).resolve().parents[3]


def start(binary: str, data_dir: str):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([binary, "serve", "--listen", f"127.0.0.1:{port}", "--data-dir", data_dir, "--workers", "1", "--log", "warn"])
    url = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                return proc, url
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("server did not start")


def arrays(rows: int, seed: int):
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((rows, 3)).astype(np.float32)
    terminals = np.zeros(rows, dtype=bool)
    timeouts = (np.arange(rows) % 200) == 199
    return dict(
        observations=obs,
        actions=rng.uniform(-2, 2, (rows, 1)).astype(np.float32),
        rewards=rng.standard_normal(rows).astype(np.float32),
        terminals=terminals,
        timeouts=timeouts,
        next_observations=np.roll(obs, -1, axis=0),
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(REPO / "target" / "release" / "bopah"))
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--calls", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        proc, url = start(a.bin, d)
        try:
            with Client(url) as c:
                small = arrays(4000, a.seed)
                ds = c.upload_arrays(**small, name="bench-small")
                job = c.submit(ds, "bc", {"steps": 10, "checkpoint_interval": 0}, seed=a.seed)
                policy = job.wait() and job.policy()
                obs = small["observations"][0]
                path = f"/v1/policies/{policy.id}/act"
                raw = c._http  # the same connection pool
                body = {"observations": [obs.astype(np.float64).tolist()], "mode": "mean"}
                for _ in range(100):  # warm both paths
                    policy.act(obs)
                    raw.post(path, json=body).json()
                client_us, raw_us = [], []
                for _ in range(a.rounds):
                    t = time.perf_counter()
                    for _ in range(a.calls):
                        np.asarray(raw.post(path, json=body).json()["actions"], dtype=np.float32)[0]
                    raw_us.append((time.perf_counter() - t) / a.calls * 1e6)
                    t = time.perf_counter()
                    for _ in range(a.calls):
                        policy.act(obs)
                    client_us.append((time.perf_counter() - t) / a.calls * 1e6)
                ratios = [x / y for x, y in zip(client_us, raw_us)]

                big = arrays(a.rows, a.seed + 1)
                upload_s = []
                for i in range(3):
                    t = time.perf_counter()
                    up = c.upload_arrays(**big, name=f"bench-{i}")
                    upload_s.append(time.perf_counter() - t)
                    assert up.info.transitions == a.rows
        finally:
            proc.terminate()
            proc.wait(timeout=20)
    median_upload = statistics.median(upload_s)
    print(
        json.dumps(
            {
                "act_calls_per_round": a.calls,
                "act_client_microseconds_median": statistics.median(client_us),
                "act_raw_httpx_microseconds_median": statistics.median(raw_us),
                "act_overhead_ratio_median": statistics.median(ratios),
                "act_overhead_ratios": ratios,
                "upload_rows": a.rows,
                "upload_seconds": upload_s,
                "upload_transitions_per_second_median": a.rows / median_upload,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    sys.exit(main())
