"""A service with ``--auth keys``: the client's ``api_key`` is what lets a request in, a
reader key cannot write, and one tenant never sees another's datasets."""

from __future__ import annotations

import subprocess

import pytest
from conftest import _binary

from bopah_client import BopahError, Client
from pendulum_data import collect


def test_keys_let_requests_in_and_keep_tenants_apart(keyed_server):
    url, make_key = keyed_server
    data = collect(episodes=2, seed=9)
    arrays = (data["observations"], data["actions"], data["rewards"], data["terminals"], data["timeouts"])
    with Client(url) as anonymous:
        with pytest.raises(BopahError) as e:
            anonymous.upload_arrays(*arrays)
        assert (e.value.status, e.value.code, e.value.field) == (401, "missing_api_key", "Authorization")
    with Client(url, api_key=make_key("acme")) as acme, Client(url, api_key=make_key("acme", "reader")) as reader:
        ds = acme.upload_arrays(*arrays)
        assert reader.dataset(ds.id).info.sha256 == ds.info.sha256
        with pytest.raises(BopahError) as e:
            reader.upload_arrays(*arrays)
        assert (e.value.status, e.value.code) == (403, "forbidden")
        with Client(url, api_key=make_key("beta")) as beta:
            with pytest.raises(BopahError) as e:
                beta.dataset(ds.id)
            assert (e.value.status, e.value.code) == (404, "not_found")
    with Client(url, api_key="bopah_" + "0" * 16 + "_" + "0" * 64) as forged:
        with pytest.raises(BopahError) as e:
            forged.dataset(ds.id)
        assert (e.value.status, e.value.code) == (401, "invalid_api_key")


def test_quota_reports_the_tenants_own_limits_and_what_it_holds(keyed_server):
    """``Client.quota`` after ``bopah tenants quota``: the tenant's own limit, the upload it
    holds (its bytes as the dataset reports them), and the refusal past that limit."""
    url, make_key = keyed_server
    subprocess.run(
        [str(_binary()), "tenants", "quota", "--tenant", "gamma", "--max-datasets", "1", "--data-dir", str(make_key.data_dir)],
        check=True,
        capture_output=True,
    )
    data = collect(episodes=2, seed=3)
    arrays = (data["observations"], data["actions"], data["rewards"], data["terminals"], data["timeouts"])
    with Client(url, api_key=make_key("gamma")) as gamma:
        before = gamma.quota()
        assert (before.tenant, before.max_datasets, before.datasets, before.own) == ("gamma", 1, 0, ["max_datasets"])
        ds = gamma.upload_arrays(*arrays)
        after = gamma.quota()
        assert (after.datasets, after.bytes) == (1, ds.info.bytes)
        with pytest.raises(BopahError) as e:
            gamma.upload_arrays(*arrays)
        assert (e.value.status, e.value.code) == (429, "quota_datasets_exceeded")
        assert gamma.quota().datasets == 1
