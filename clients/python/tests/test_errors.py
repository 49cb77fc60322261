"""Every refusal reaches the caller as a BopahError with the service's status, code, field and
row; a job that does not succeed raises JobFailed from wait()."""

from __future__ import annotations

import numpy as np
import pytest

from bopah_client import BopahError, JobFailed
from pendulum_data import collect

MISSING = "00000000-0000-4000-8000-000000000000"


def refused(call, *args, **kwargs) -> BopahError:
    with pytest.raises(BopahError) as e:
        call(*args, **kwargs)
    return e.value


@pytest.fixture(scope="module")
def data():
    return collect(episodes=2, seed=5)


def test_bad_uploads_name_the_array_and_row(client, data):
    rewards = data["rewards"].copy()
    rewards[5] = np.nan
    e = refused(client.upload_arrays, data["observations"], data["actions"], rewards, data["terminals"])
    assert (e.status, e.code, e.field, e.row) == (422, "invalid_dataset", "rewards[5]", 6)
    e = refused(client.upload_arrays, data["observations"], data["actions"], data["rewards"][:-1], data["terminals"])
    assert (e.status, e.code, e.field) == (422, "invalid_dataset", "rewards")
    e = refused(client.upload_tabular, [{"episode": 0, "state": 0, "action": 0, "reward": float("nan"), "next_state": 1, "terminal": True}])
    assert (e.status, e.code, e.field) == (422, "invalid_dataset", "reward")
    e = refused(client.upload_tabular, [])
    assert (e.status, e.code) == (422, "empty_dataset")


def test_bad_jobs_and_missing_things(client, data):
    ds = client.upload_arrays(data["observations"], data["actions"], data["rewards"], data["terminals"], data["timeouts"])
    e = refused(client.submit, ds, "no-such-algorithm")
    assert (e.status, e.code, e.field) == (422, "unknown_algorithm", "algorithm")
    e = refused(client.submit, ds, "bopah")
    assert (e.status, e.code) == (422, "unsupported_kind")
    e = refused(client.submit, ds, "bc", {"steps": -1})
    assert (e.status, e.code, e.field) == (422, "invalid_params", "params.steps")
    e = refused(client.submit, MISSING, "bc")
    assert (e.status, e.code) == (404, "not_found")
    assert refused(client.policy, MISSING).code == "not_found"
    assert (refused(client.job, "NOT-AN-ID").status, refused(client.job, "NOT-AN-ID").code) == (400, "invalid_id")

    job = client.submit(ds, "bc", {"steps": 50, "checkpoint_interval": 0})
    job.wait()
    policy = job.policy()
    e = refused(policy.act, np.zeros((2, 4)))
    assert (e.status, e.code, e.field) == (422, "observation_shape", "observations[0]")
    e = refused(policy.act, np.zeros(3), mode="best-of-n")
    assert (e.status, e.code, e.field) == (422, "invalid_request", "mode")
    assert (refused(job.cancel).status, refused(job.cancel).code) == (409, "job_finished")


def test_a_canceled_job_raises_from_wait_and_has_no_result(client, data):
    ds = client.upload_arrays(data["observations"], data["actions"], data["rewards"], data["terminals"], data["timeouts"])
    job = client.submit(ds, "ac-bopah", {"steps": 1_000_000, "checkpoint_interval": 0, "validation_fraction": 0.5})
    assert job.cancel().status in ("canceled", "queued", "running")
    with pytest.raises(JobFailed) as e:
        job.wait(timeout=60)
    assert (e.value.job_status, e.value.code) == ("canceled", "canceled")
    assert refused(job.result).code == "no_result"
    assert refused(job.policy).code == "no_result"


def test_retries_with_a_key_create_nothing_new_and_deletes_take_things_away(client, data):
    args = (data["observations"], data["actions"], data["rewards"], data["terminals"], data["timeouts"])
    a = client.upload_arrays(*args, name="keyed", idempotency_key="ds-1")
    b = client.upload_arrays(*args, name="keyed", idempotency_key="ds-1")
    assert a.id == b.id
    e = refused(client.upload_arrays, *args, name="other", idempotency_key="ds-1")
    assert (e.status, e.code) == (409, "idempotency_key_reused")
    params = {"steps": 20, "checkpoint_interval": 0, "validation_fraction": 0.5}
    j1 = client.submit(a, "bc", params, seed=4, idempotency_key="job-1")
    j2 = client.submit(a, "bc", params, seed=4, idempotency_key="job-1")
    assert j1.id == j2.id
    assert refused(client.submit, a, "bc", params, seed=5, idempotency_key="job-1").code == "idempotency_key_reused"

    # The stream resumes after the last event seen: a second follow still ends with the result.
    first = next(iter(j1.events()))
    assert j1.last_event_id and first.id == j1.id
    assert j1.wait().status == "succeeded"
    policy = j1.policy()
    assert policy.id in [p.id for p in client.policies(limit=1000)]
    policy.delete()
    assert refused(client.policy, policy.id).code == "not_found"
    j1.delete()
    assert refused(client.job, j1.id).code == "not_found"
