"""What the service answers, as dataclasses. Each keeps the whole answer in ``raw``, so fields
the service adds later stay reachable."""

from __future__ import annotations

from dataclasses import MISSING, dataclass, field, fields
from typing import Any, Dict, List, Optional, Type, TypeVar

T = TypeVar("T")


def _flat(cls: Type[T], d: Dict[str, Any]) -> T:
    """A flat dataclass from an answer: each field from its key (required ones must be there,
    optional ones default), and the whole answer as ``raw``."""
    values: Dict[str, Any] = {}
    for f in fields(cls):  # type: ignore[arg-type]
        if f.name == "raw":
            values["raw"] = d
        elif f.default is MISSING and f.default_factory is MISSING:
            values[f.name] = d[f.name]
        else:
            values[f.name] = d.get(f.name, f.default)
    return cls(**values)


@dataclass(frozen=True)
class DatasetInfo:
    """A stored dataset (``POST /v1/datasets``, ``GET /v1/datasets/{id}``)."""

    id: str
    name: str
    kind: str
    format: str
    episodes: int
    transitions: int
    bytes: int
    sha256: str
    created_at: str
    states: Optional[int] = None
    actions: Optional[int] = None
    observation_dim: Optional[int] = None
    action_dim: Optional[int] = None
    summary: Optional[Dict[str, Any]] = None
    raw: Dict[str, Any] = field(default_factory=dict, repr=False)

    @staticmethod
    def of(d: Dict[str, Any]) -> "DatasetInfo":
        return _flat(DatasetInfo, d)


@dataclass(frozen=True)
class Progress:
    """How far a job is: ``step`` of ``total``, with its rate and the seconds it has left."""

    step: int
    total: int
    fraction: float
    message: Optional[str] = None
    steps_per_second: Optional[float] = None
    eta_seconds: Optional[float] = None

    @staticmethod
    def of(d: Optional[Dict[str, Any]]) -> "Progress":
        d = d or {}
        return Progress(
            step=int(d.get("step") or 0),
            total=int(d.get("total") or 0),
            fraction=float(d.get("fraction") or 0.0),
            message=d.get("message"),
            steps_per_second=d.get("steps_per_second"),
            eta_seconds=d.get("eta_seconds"),
        )


FINISHED = ("succeeded", "failed", "canceled")


@dataclass(frozen=True)
class JobInfo:
    """A job as the service reports it (``GET /v1/jobs/{id}``, and each SSE event)."""

    id: str
    status: str
    algorithm: str
    dataset_id: str
    seed: int
    progress: Progress
    params: Dict[str, Any]
    policy_id: Optional[str]
    error: Optional[Dict[str, Any]]
    attempts: int
    enqueued_at: str
    started_at: Optional[str]
    finished_at: Optional[str]
    raw: Dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def finished(self) -> bool:
        return self.status in FINISHED

    @staticmethod
    def of(d: Dict[str, Any]) -> "JobInfo":
        return JobInfo(
            id=d["id"],
            status=d["status"],
            algorithm=d["algorithm"],
            dataset_id=d["dataset_id"],
            seed=d["seed"],
            progress=Progress.of(d.get("progress")),
            params=d.get("params") or {},
            policy_id=d.get("policy_id"),
            error=d.get("error"),
            attempts=d.get("attempts", 0),
            enqueued_at=d.get("enqueued_at", ""),
            started_at=d.get("started_at"),
            finished_at=d.get("finished_at"),
            raw=d,
        )


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of a continuous policy in its environment, under both yardsticks."""

    step: int
    episodes: int
    mean_return: float
    std_error: float
    mean_action_return: Optional[float]
    mean_action_std_error: Optional[float]
    best_of_n_return: Optional[float]
    best_of_n_std_error: Optional[float]

    @staticmethod
    def of(d: Dict[str, Any]) -> "Evaluation":
        return Evaluation(
            step=d["step"],
            episodes=d["episodes"],
            mean_return=d["mean_return"],
            std_error=d["std_error"],
            mean_action_return=d.get("mean_action_return"),
            mean_action_std_error=d.get("mean_action_std_error"),
            best_of_n_return=d.get("best_of_n_return"),
            best_of_n_std_error=d.get("best_of_n_std_error"),
        )


@dataclass(frozen=True)
class JobResult:
    """A succeeded job's result (``GET /v1/jobs/{id}/result``).

    ``kind`` is ``tabular`` or ``continuous``. ``alpha`` is the learned alpha (a tabular job's
    per-state values; a continuous job's ``xi``, centres and summary), ``validation_curve`` its
    path, ``evaluations`` a continuous job's returns in its environment (when it had one).
    """

    kind: str
    job_id: str
    algorithm: str
    policy_id: str
    seconds: float
    alpha: Optional[Dict[str, Any]]
    validation_curve: List[Dict[str, Any]]
    evaluations: List[Evaluation]
    validation_return: Optional[float] = None
    behaviour_validation_return: Optional[float] = None
    raw: Dict[str, Any] = field(default_factory=dict, repr=False)

    @staticmethod
    def of(d: Dict[str, Any]) -> "JobResult":
        return JobResult(
            kind=d.get("kind", "tabular"),
            job_id=d["job_id"],
            algorithm=d["algorithm"],
            policy_id=d["policy_id"],
            seconds=d.get("seconds", 0.0),
            alpha=d.get("alpha"),
            validation_curve=d.get("validation_curve") or [],
            evaluations=[Evaluation.of(e) for e in d.get("evaluations") or []],
            validation_return=d.get("validation_return"),
            behaviour_validation_return=d.get("behaviour_validation_return"),
            raw=d,
        )


@dataclass(frozen=True)
class PolicyInfo:
    """A trained policy's metadata (``GET /v1/policies/{id}``)."""

    id: str
    job_id: str
    dataset_id: str
    kind: str
    algorithm: str
    sha256: str
    created_at: str
    states: Optional[int] = None
    actions: Optional[int] = None
    observation_dim: Optional[int] = None
    action_dim: Optional[int] = None
    raw: Dict[str, Any] = field(default_factory=dict, repr=False)

    @staticmethod
    def of(d: Dict[str, Any]) -> "PolicyInfo":
        return _flat(PolicyInfo, d)


@dataclass(frozen=True)
class Quota:
    """The caller's tenant's quotas (``GET /v1/quota``): each ``max_*`` the limit that holds
    (``None``: no limit), what the tenant holds, and which limits are its own (``own``; the
    rest are the server's ``--tenant-max-*``)."""

    tenant: str
    bytes: int
    datasets: int
    active_jobs: int
    max_bytes: Optional[int] = None
    max_datasets: Optional[int] = None
    max_active_jobs: Optional[int] = None
    max_steps: Optional[int] = None
    own: List[str] = field(default_factory=list)
    raw: Dict[str, Any] = field(default_factory=dict, repr=False)

    @staticmethod
    def of(d: Dict[str, Any]) -> "Quota":
        return _flat(Quota, d)
