"""The client: datasets in, jobs followed, policies served.

>>> from bopah_client import Client
>>> c = Client("http://127.0.0.1:8080")
>>> ds = c.upload_arrays(observations=obs, actions=act, rewards=rew, terminals=done, name="pendulum")
>>> job = c.submit(ds, "ac-bopah", {"steps": 100000, "environment": "pendulum-v1"}, seed=0)
>>> job.wait(progress=True)
>>> policy = job.policy()
>>> policy.act(obs[0])            # one observation in, one action out (numpy)
"""

from __future__ import annotations

import json
import time
from typing import Any, Dict, Iterator, List, Mapping, Optional, Union
from urllib.parse import urlencode

import httpx
import numpy as np

from . import formats
from .errors import BopahError, JobFailed, from_response
from .types import DatasetInfo, JobInfo, JobResult, PolicyInfo, Quota

DatasetRef = Union[str, DatasetInfo, "Dataset"]


class Client:
    """A connection to one bopah service.

    ``api_key`` is sent as ``Authorization: Bearer KEY`` (for a service that checks keys).
    Every refused request raises :class:`BopahError` with the service's code, field and row.
    """

    def __init__(self, base_url: str, api_key: Optional[str] = None, timeout: float = 60.0) -> None:
        headers = {"authorization": f"Bearer {api_key}"} if api_key else {}
        self.base_url = base_url.rstrip("/")
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- plumbing -------------------------------------------------------------------------

    def _request(self, method: str, path: str, **kw: Any) -> httpx.Response:
        r = self._http.request(method, path, **kw)
        if r.status_code >= 400:
            try:
                body = r.json()
            except ValueError:
                body = None
            raise from_response(r.status_code, body, r.text)
        return r

    def _json(self, method: str, path: str, **kw: Any) -> Any:
        return self._request(method, path, **kw).json()

    def health(self) -> Dict[str, Any]:
        """``GET /healthz``."""
        return self._json("GET", "/healthz")

    def quota(self) -> Quota:
        """``GET /v1/quota``: the tenant's limits and what it holds against them."""
        return Quota.of(self._json("GET", "/v1/quota"))

    # -- datasets -------------------------------------------------------------------------

    def _upload(
        self, body: bytes, fmt: str, content_type: str, name: Optional[str], idempotency_key: Optional[str] = None, **query: Any
    ) -> "Dataset":
        # The service needs a name; unnamed uploads are named after their format.
        q = {"format": fmt, "name": name if name is not None else f"{fmt}-upload"}
        q.update({k: v for k, v in query.items() if v is not None})
        headers = {"content-type": content_type}
        if idempotency_key is not None:
            headers["idempotency-key"] = idempotency_key
        d = self._json("POST", f"/v1/datasets?{urlencode(q)}", content=body, headers=headers)
        return Dataset(self, DatasetInfo.of(d))

    def upload_arrays(
        self,
        observations: Any,
        actions: Any,
        rewards: Any,
        terminals: Any,
        timeouts: Any = None,
        next_observations: Any = None,
        name: Optional[str] = None,
        idempotency_key: Optional[str] = None,
    ) -> "Dataset":
        """Upload continuous transitions from arrays (numpy or anything array-like), sent as
        NPZ. Without ``timeouts`` there are none; without ``next_observations`` each row's is
        the next row's within its episode (episodes end at ``terminals | timeouts``). With
        ``idempotency_key``, a retry of the same upload returns the first dataset."""
        body = formats.npz_bytes(observations, actions, rewards, terminals, timeouts, next_observations)
        return self._upload(body, "npz", "application/octet-stream", name, idempotency_key)

    def upload_d4rl(self, data: Mapping[str, Any], name: Optional[str] = None) -> "Dataset":
        """Upload a D4RL dict, as ``env.get_dataset()`` or ``d4rl.qlearning_dataset(env)``
        give it."""
        return self.upload_arrays(**formats.d4rl_arrays(data), name=name)

    def upload_minari(self, dataset: Any, name: Optional[str] = None) -> "Dataset":
        """Upload a Minari dataset (its id, loaded with ``minari.load_dataset``, or the dataset
        object), converted episode by episode (see :mod:`bopah_client.formats` for the fields
        kept). Box spaces give a continuous dataset, Discrete ones a tabular one."""
        if isinstance(dataset, str):
            import minari

            dataset = minari.load_dataset(dataset)
        label = name or getattr(dataset, "id", None) or getattr(dataset.spec, "dataset_id", None)
        kind, data = formats.minari_episodes(dataset)
        if kind == "tabular":
            return self.upload_tabular(
                data, name=label, states=int(dataset.observation_space.n), actions=int(dataset.action_space.n)
            )
        return self.upload_arrays(**data, name=label)

    def upload_tabular(
        self,
        rows: Any,
        name: Optional[str] = None,
        states: Optional[int] = None,
        actions: Optional[int] = None,
    ) -> "Dataset":
        """Upload tabular transitions: a list of dicts or a pandas DataFrame with the fields
        episode, step, state, action, reward, next_state, terminal (timeout and behaviour_prob
        optional). ``states`` and ``actions`` are inferred when not given."""
        body = formats.jsonl_bytes(formats.tabular_rows(rows))
        return self._upload(body, "jsonl", "application/x-ndjson", name, states=states, actions=actions)

    def dataset(self, dataset_id: str) -> "Dataset":
        return Dataset(self, DatasetInfo.of(self._json("GET", f"/v1/datasets/{dataset_id}")))

    def datasets(self, limit: int = 50, offset: int = 0) -> List[DatasetInfo]:
        page = self._json("GET", f"/v1/datasets?limit={limit}&offset={offset}")
        return [DatasetInfo.of(d) for d in page["datasets"]]

    # -- jobs -----------------------------------------------------------------------------

    def submit(
        self,
        dataset: DatasetRef,
        algorithm: str,
        params: Optional[Mapping[str, Any]] = None,
        seed: int = 0,
        idempotency_key: Optional[str] = None,
    ) -> "Job":
        """Queue a training job; returns at once (the job runs on the service's workers). With
        ``idempotency_key``, a retry of the same submission returns the first job."""
        body = {"dataset_id": _dataset_id(dataset), "algorithm": algorithm, "params": dict(params or {}), "seed": seed}
        headers = {"idempotency-key": idempotency_key} if idempotency_key is not None else {}
        return Job(self, JobInfo.of(self._json("POST", "/v1/jobs", json=body, headers=headers)))

    def job(self, job_id: str) -> "Job":
        return Job(self, JobInfo.of(self._json("GET", f"/v1/jobs/{job_id}")))

    # -- policies -------------------------------------------------------------------------

    def policy(self, policy_id: str) -> "Policy":
        return Policy(self, PolicyInfo.of(self._json("GET", f"/v1/policies/{policy_id}")))

    def policies(self, limit: int = 50, offset: int = 0) -> List[PolicyInfo]:
        page = self._json("GET", f"/v1/policies?limit={limit}&offset={offset}")
        return [PolicyInfo.of(p) for p in page["policies"]]


def _dataset_id(d: DatasetRef) -> str:
    if isinstance(d, str):
        return d
    if isinstance(d, Dataset):
        return d.id
    return d.id


class Dataset:
    """A stored dataset."""

    def __init__(self, client: Client, info: DatasetInfo) -> None:
        self.client, self.info = client, info

    @property
    def id(self) -> str:
        return self.info.id

    def refresh(self) -> DatasetInfo:
        """The dataset again, with its summary (episode lengths, returns, dropped rows...)."""
        self.info = DatasetInfo.of(self.client._json("GET", f"/v1/datasets/{self.id}"))
        return self.info

    def download(self) -> bytes:
        """The upload as it came (its sha256 is ``info.sha256``)."""
        return self.client._request("GET", f"/v1/datasets/{self.id}/download").content

    def delete(self) -> None:
        self.client._request("DELETE", f"/v1/datasets/{self.id}")

    def __repr__(self) -> str:
        return f"Dataset({self.id!r}, {self.info.kind}, {self.info.transitions} transitions)"


class Job:
    """A training job."""

    def __init__(self, client: Client, info: JobInfo) -> None:
        self.client, self.info = client, info
        self.last_event_id: Optional[str] = None

    @property
    def id(self) -> str:
        return self.info.id

    @property
    def status(self) -> str:
        return self.info.status

    def refresh(self) -> JobInfo:
        self.info = JobInfo.of(self.client._json("GET", f"/v1/jobs/{self.id}"))
        return self.info

    def events(self) -> Iterator[JobInfo]:
        """The job's server-sent events: its state now, then each change, until it ends. A
        second call resumes after the last event seen (``Last-Event-ID``)."""
        from httpx_sse import connect_sse

        headers = {"last-event-id": self.last_event_id} if self.last_event_id else {}
        with connect_sse(self.client._http, "GET", f"/v1/jobs/{self.id}/events", timeout=None, headers=headers) as source:
            if source.response.status_code >= 400:
                source.response.read()
                raise from_response(source.response.status_code, _maybe_json(source.response), source.response.text)
            for event in source.iter_sse():
                if event.event not in ("progress", "status"):
                    continue
                info = JobInfo.of(json.loads(event.data))
                self.info = info
                self.last_event_id = event.id or self.last_event_id
                yield info
                if info.finished:
                    return

    def wait(self, progress: bool = False, timeout: Optional[float] = None, raise_on_failure: bool = True) -> JobInfo:
        """Follow the job until it ends, over its event stream (polling if the stream drops).

        ``progress=True`` shows a tqdm bar of steps with the rate and the ETA the service
        reports. A job that ends ``failed`` or ``canceled`` raises :class:`JobFailed` unless
        ``raise_on_failure`` is false."""
        start = time.monotonic()
        bar = None
        try:
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=max(self.info.progress.total, 1), unit="step", desc=f"{self.info.algorithm} {self.id[:8]}")
            while not self.info.finished:
                try:
                    for info in self.events():
                        if bar is not None:
                            _update_bar(bar, info)
                        if timeout is not None and time.monotonic() - start > timeout:
                            raise TimeoutError(f"job {self.id} still {info.status} after {timeout} s")
                except (httpx.TransportError, httpx.StreamError):
                    pass
                if not self.info.finished:
                    if timeout is not None and time.monotonic() - start > timeout:
                        raise TimeoutError(f"job {self.id} still {self.info.status} after {timeout} s")
                    time.sleep(0.2)
                    self.refresh()
            if bar is not None:
                _update_bar(bar, self.info)
        finally:
            if bar is not None:
                bar.close()
        if raise_on_failure and self.info.status != "succeeded":
            err = self.info.error or {}
            raise JobFailed(self.id, self.info.status, err.get("code", self.info.status), err.get("message", ""))
        return self.info

    def result(self) -> JobResult:
        """The succeeded job's result (409 ``no_result`` before that)."""
        return JobResult.of(self.client._json("GET", f"/v1/jobs/{self.id}/result"))

    def policy(self) -> "Policy":
        """The trained policy (the job must have succeeded)."""
        if self.info.policy_id is None:
            self.refresh()
        if self.info.policy_id is None:
            raise BopahError(409, "no_result", f"job {self.id} is {self.info.status} and has no policy")
        return self.client.policy(self.info.policy_id)

    def delete(self) -> None:
        """Delete the finished job with its result and policy (409 ``job_not_finished`` before)."""
        self.client._request("DELETE", f"/v1/jobs/{self.id}")

    def cancel(self) -> JobInfo:
        """Cancel: a queued job at once, a running one at its next step (409 ``job_finished``
        for a job that already ended)."""
        self.info = JobInfo.of(self.client._json("POST", f"/v1/jobs/{self.id}/cancel"))
        return self.info

    def __repr__(self) -> str:
        return f"Job({self.id!r}, {self.info.algorithm}, {self.info.status})"


def _update_bar(bar: Any, info: JobInfo) -> None:
    p = info.progress
    if p.total and bar.total != p.total:
        bar.total = p.total
    bar.n = min(p.step, bar.total)
    postfix = {"status": info.status}
    if p.steps_per_second:
        postfix["steps/s"] = f"{p.steps_per_second:.1f}"
    if p.eta_seconds is not None:
        postfix["eta"] = f"{p.eta_seconds:.0f}s"
    bar.set_postfix(postfix, refresh=False)
    bar.refresh()


def _maybe_json(r: httpx.Response) -> Any:
    try:
        return r.json()
    except ValueError:
        return None


class Policy:
    """A served policy: ``act`` over HTTP, the file, or an ONNX model of it."""

    def __init__(self, client: Client, info: PolicyInfo) -> None:
        self.client, self.info = client, info

    @property
    def id(self) -> str:
        return self.info.id

    @property
    def kind(self) -> str:
        return self.info.kind

    def act_raw(self, states_or_observations: Any, mode: Optional[str] = None, seed: Optional[int] = None) -> Dict[str, Any]:
        """The service's whole answer for a batch (actions, log_probs, and per mode more)."""
        if self.kind == "tabular":
            body: Dict[str, Any] = {"states": [int(s) for s in np.asarray(states_or_observations).reshape(-1)]}
        else:
            body = {"observations": np.asarray(states_or_observations, dtype=np.float64).tolist()}
        if mode is not None:
            body["mode"] = mode
        if seed is not None:
            body["seed"] = seed
        return self.client._json("POST", f"/v1/policies/{self.id}/act", json=body)

    def act(self, x: Any, mode: Optional[str] = None, seed: Optional[int] = None) -> Any:
        """Actions for one state or observation, or a batch: numpy in, numpy out.

        Continuous modes: ``mean`` (the default here: ``max_action tanh(mean)``), ``sample``,
        ``distribution``, ``best-of-n``; tabular: ``greedy`` (default here), ``sample``,
        ``distribution``. A single observation (1-D) gives one action (1-D); a batch (2-D) gives
        ``[batch, action_dim]``. Tabular: an int gives an int, an array an int64 array."""
        if self.kind == "tabular":
            states = np.asarray(x)
            answer = self.act_raw(states, mode or "greedy", seed)
            actions = np.asarray(answer["actions"], dtype=np.int64)
            return int(actions[0]) if states.ndim == 0 else actions
        batch, single = formats.as_batch(np.asarray(x, dtype=np.float64), 2)
        answer = self.act_raw(batch, mode or "mean", seed)
        actions = np.asarray(answer["actions"], dtype=np.float32)
        return actions[0] if single else actions

    def delete(self) -> None:
        """Delete the policy and its file (its job and result stay)."""
        self.client._request("DELETE", f"/v1/policies/{self.id}")

    def download(self) -> Dict[str, Any]:
        """The policy file: the networks or table, alpha and provenance (self-describing JSON)."""
        return self.client._json("GET", f"/v1/policies/{self.id}/download")

    def onnx(self, path: Optional[str] = None) -> bytes:
        """The policy as an ONNX model (``download?format=onnx``), written to ``path`` too when
        given. Continuous: inputs ``observation`` and ``noise`` (standard normal for a
        tanh-Gaussian actor, the latent for a VAE decoder; zeros give the mean action), outputs
        ``action`` (and ``mean``, ``log_std`` for a tanh-Gaussian actor). Tabular: input
        ``state``, outputs ``probabilities`` and the greedy ``action``."""
        content = self.client._request("GET", f"/v1/policies/{self.id}/download", params={"format": "onnx"}).content
        if path is not None:
            with open(path, "wb") as f:
                f.write(content)
        return content

    def onnx_session(self) -> "OnnxPolicy":
        """An onnxruntime session of :meth:`onnx`, acting without the service."""
        return OnnxPolicy(self.onnx(), self.kind)

    def __repr__(self) -> str:
        return f"Policy({self.id!r}, {self.info.kind}, {self.info.algorithm})"


class OnnxPolicy:
    """A downloaded ONNX policy run by onnxruntime. ``act`` gives the mean action (continuous,
    zero noise) or the greedy action (tabular), as :meth:`Policy.act` does by default;
    ``sample`` draws with the graph's ``noise`` input; ``run`` returns every output."""

    def __init__(self, model: bytes, kind: str) -> None:
        import onnxruntime

        self.kind = kind
        self.session = onnxruntime.InferenceSession(model, providers=["CPUExecutionProvider"])
        self.outputs = [o.name for o in self.session.get_outputs()]
        inputs = {i.name: i for i in self.session.get_inputs()}
        self.noise_dim = int(inputs["noise"].shape[1]) if "noise" in inputs else 0

    def run(self, x: Any, noise: Any = None) -> Dict[str, np.ndarray]:
        """Every output for a batch (``noise`` defaults to zeros)."""
        if self.kind == "tabular":
            values = self.session.run(self.outputs, {"state": np.asarray(x, dtype=np.int64).reshape(-1)})
            return dict(zip(self.outputs, values))
        batch = np.asarray(x, dtype=np.float32)
        if noise is None:
            noise = np.zeros((len(batch), self.noise_dim), dtype=np.float32)
        values = self.session.run(self.outputs, {"observation": batch, "noise": np.asarray(noise, dtype=np.float32)})
        return dict(zip(self.outputs, values))

    def act(self, x: Any) -> Any:
        if self.kind == "tabular":
            states = np.asarray(x, dtype=np.int64)
            actions = self.run(states)["action"]
            return int(actions[0]) if states.ndim == 0 else actions
        batch, single = formats.as_batch(np.asarray(x, dtype=np.float32), 2)
        actions = self.run(batch)["action"]
        return actions[0] if single else actions

    def sample(self, x: Any, rng: np.random.Generator) -> np.ndarray:
        """A draw for each observation: standard normal noise (a VAE decoder clips it to its
        latent range inside the graph; its own sampler clips a standard normal the same way)."""
        batch, single = formats.as_batch(np.asarray(x, dtype=np.float32), 2)
        actions = self.run(batch, rng.standard_normal((len(batch), self.noise_dim)))["action"]
        return actions[0] if single else actions

    def probabilities(self, states: Any) -> np.ndarray:
        """A tabular policy's ``pi(.|s)`` rows."""
        return self.run(states)["probabilities"]
