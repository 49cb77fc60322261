"""Python client for the bopah offline-RL service.

``Client`` uploads datasets (numpy arrays, D4RL dicts, Minari datasets, pandas DataFrames),
submits jobs and follows them, and serves the trained ``Policy`` (``act``, ``download``,
``onnx``). ``bopah_client.gym.evaluate`` rolls a policy out in a Gymnasium environment.
"""

from .client import Client, Dataset, Job, OnnxPolicy, Policy
from .errors import BopahError, JobFailed
from .types import DatasetInfo, Evaluation, JobInfo, JobResult, PolicyInfo, Progress, Quota

__all__ = [
    "Client",
    "Dataset",
    "Job",
    "Policy",
    "OnnxPolicy",
    "BopahError",
    "JobFailed",
    "DatasetInfo",
    "Evaluation",
    "JobInfo",
    "JobResult",
    "PolicyInfo",
    "Progress",
    "Quota",
]
__version__ = "0.1.0"
