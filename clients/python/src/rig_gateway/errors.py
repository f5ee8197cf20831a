"""Errors raised by the client: every refusal of the gateway is a problem+json document
(RFC 9457) and becomes a :class:`ProblemError` that says what to change."""

from __future__ import annotations

import json
from typing import Any, Optional


class RigGatewayError(Exception):
    """Base of the client's errors."""


class ProblemError(RigGatewayError):
    """The gateway refused a request; its problem+json fields as attributes.

    ``status`` is the HTTP status, ``kind`` the problem type's last path segment
    (``validation``, ``not-found``, ``conflict``, ...), ``detail`` what went wrong and what to
    change, ``field`` the offending field's path for validation errors (``gains.alpha``).
    """

    def __init__(self, status: int, kind: str, title: str, detail: str, field: Optional[str] = None,
                 method: str = "", url: str = "") -> None:
        self.status = status
        self.kind = kind
        self.title = title
        self.detail = detail
        self.field = field
        self.method = method
        self.url = url
        where = f" (field {field})" if field else ""
        super().__init__(f"{status} {title}: {detail}{where} [{method} {url}]")

    @classmethod
    def from_response(cls, status: int, body: bytes, method: str, url: str) -> "ProblemError":
        """A problem from a response body; a body that is not problem+json is kept as text."""
        try:
            doc: Any = json.loads(body)
        except ValueError:
            doc = None
        if not isinstance(doc, dict):
            text = body.decode("utf-8", "replace").strip()[:500]
            return cls(status, "unknown", "HTTP error", text or "no body", None, method, url)
        kind = str(doc.get("type", "")).rstrip("/").rsplit("/", 1)[-1] or "unknown"
        field = doc.get("field")
        return cls(int(doc.get("status", status)), kind, str(doc.get("title", "")), str(doc.get("detail", "")),
                   str(field) if field is not None else None, method, url)


class ExperimentFailed(RigGatewayError):
    """An experiment ended without succeeding (failed, cancelled, aborted)."""

    def __init__(self, experiment: dict[str, Any]) -> None:
        self.experiment = experiment
        super().__init__(f"experiment {experiment.get('id')} ended {experiment.get('status')}: "
                         f"{experiment.get('error') or 'no error recorded'}")


class WaitTimeout(RigGatewayError):
    """An experiment did not end within the time given to :meth:`Client.wait`."""
