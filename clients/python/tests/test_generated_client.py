"""A client generated from the service's own `/openapi.json` by openapi-python-client runs the
upload -> job -> result -> act round trip unchanged: what it cannot express is a defect of the
spec, and this test is where it shows."""

from __future__ import annotations

import importlib
import io
import json
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np


def generate(server: str, into: Path) -> None:
    spec = into / "openapi.json"
    spec.write_text(httpx.get(f"{server}/openapi.json").text)
    config = into / "config.json"
    config.write_text(json.dumps({"package_name_override": "bopah_generated", "project_name_override": "bopah-generated"}))
    cli = Path(sys.executable).parent / "openapi-python-client"
    done = subprocess.run(
        [str(cli), "generate", "--path", str(spec), "--meta", "none", "--output-path", str(into / "bopah_generated"), "--config", str(config)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    # Every operation is generated: nothing of the spec was beyond the generator.
    assert "will not be generated" not in done.stdout + done.stderr, done.stdout + done.stderr


def test_a_generated_client_runs_the_round_trip(server, tmp_path, monkeypatch):
    generate(server, tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    g = importlib.import_module("bopah_generated")
    from bopah_generated.api.datasets import upload_dataset
    from bopah_generated.api.jobs import get_job, get_result, submit_job
    from bopah_generated.api.policies import act, download_policy
    from bopah_generated.models import ActRequest, Algorithm, JobRequest, TabularActMode, UploadFormat
    from bopah_generated.types import File

    client = g.Client(base_url=server)
    rows = "".join(
        json.dumps(r) + "\n"
        for r in [
            {"episode": 0, "step": 0, "state": 0, "action": 1, "reward": 0.0, "next_state": 1, "terminal": False},
            {"episode": 0, "step": 1, "state": 1, "action": 0, "reward": 1.0, "next_state": 2, "terminal": True},
            {"episode": 1, "step": 0, "state": 0, "action": 0, "reward": 0.0, "next_state": 2, "terminal": True},
        ]
    ).encode()
    up = upload_dataset.sync_detailed(
        client=client,
        body=File(payload=io.BytesIO(rows), mime_type="application/octet-stream"),
        name="generated",
        format_=UploadFormat.JSONL,
        idempotency_key="generated-1",
    )
    assert up.status_code == 201, up.content
    dataset = up.parsed
    assert (dataset.transitions, dataset.states, dataset.actions) == (3, 3, 2)

    job = submit_job.sync(
        client=client,
        body=JobRequest.from_dict({"dataset_id": str(dataset.id), "algorithm": Algorithm.BOPAH.value, "params": {"dof": "per-state", "folds": 2}, "seed": 7}),
    )
    assert job.status.value == "queued"
    for _ in range(600):
        job = get_job.sync(str(job.id), client=client)
        if job.status.value in ("succeeded", "failed", "canceled"):
            break
        time.sleep(0.05)
    assert job.status.value == "succeeded", job
    result = get_result.sync(str(job.id), client=client)
    values = result.to_dict()["alpha"]["values"]
    assert len(values) == 3 and all(v > 0 for v in values)

    policy_id = result.to_dict()["policy_id"]
    answer = act.sync(policy_id, client=client, body=ActRequest(states=[0, 1, 2], mode=TabularActMode.DISTRIBUTION))
    table = np.asarray(httpx.get(f"{server}/v1/policies/{policy_id}/download").json()["probabilities"])
    assert answer.to_dict()["actions"] == list(table.argmax(axis=1))
    np.testing.assert_allclose(np.asarray(answer.to_dict()["probabilities"]), table, rtol=0, atol=0)
    # The policy file as JSON. (`format=onnx` answers the same 200 with another content type,
    # which the generator cannot tell apart: it parses every 200 of the route as JSON.)
    file = download_policy.sync(policy_id, client=client)
    assert np.array_equal(np.asarray(file.to_dict()["probabilities"]), table)
