"""Errors the service answers, as exceptions that keep its ``code``, ``field`` and ``row``."""

from __future__ import annotations

from typing import Any, Optional


class BopahError(Exception):
    """A refused request: the HTTP ``status`` and the service's error body.

    ``code`` is one of the service's error codes (``invalid_dataset``, ``not_found``, ...; the
    table is in the service's ``docs/api.md``), ``field`` names the offending field when there
    is one (``rewards``, ``observations[3]``, ``params.steps``) and ``row`` the offending row of
    an upload.
    """

    def __init__(
        self,
        status: int,
        code: str,
        message: str,
        field: Optional[str] = None,
        row: Optional[int] = None,
        body: Any = None,
    ) -> None:
        super().__init__(f"{status} {code}: {message}" + (f" (field {field})" if field else "") + (f" (row {row})" if row is not None else ""))
        self.status = status
        self.code = code
        self.message = message
        self.field = field
        self.row = row
        self.body = body


class JobFailed(BopahError):
    """A job that ended ``failed`` or ``canceled``; ``code`` is the job's error code."""

    def __init__(self, job_id: str, status: str, code: str, message: str) -> None:
        super().__init__(200, code, f"job {job_id} {status}: {message}")
        self.job_id = job_id
        self.job_status = status


def from_response(status: int, body: Any, text: str) -> BopahError:
    """The exception for a non-2xx answer (a body without the error shape keeps its text)."""
    error = body.get("error") if isinstance(body, dict) else None
    if isinstance(error, dict):
        return BopahError(
            status,
            str(error.get("code", "unknown")),
            str(error.get("message", "")),
            error.get("field"),
            error.get("row"),
            body,
        )
    return BopahError(status, "unknown", text[:500], body=body)
