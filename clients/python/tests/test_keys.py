"""A service with ``--auth keys``: the client's ``api_key`` is what lets a request in, a
reader key cannot write, and one tenant never sees another's datasets."""

from __future__ import annotations

import pytest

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
