"""The HTTP and WebSocket client of rig-gateway (the OpenAPI document is served at
``/api/v1/openapi.json``; live messages are described in the gateway's TELEMETRY.md)."""

from __future__ import annotations

import json
import os
import shutil
import time
import urllib.error
import urllib.parse
import urllib.request
from typing import Any, Callable, Generator, Mapping, Optional, Union

from .errors import ExperimentFailed, ProblemError, WaitTimeout
from .samples import Samples, from_export

#: Statuses after which an experiment never changes.
TERMINAL = ("succeeded", "failed", "cancelled", "aborted")

Progress = Union[bool, Callable[[dict[str, Any]], None]]


def _print_progress(e: dict[str, Any]) -> None:
    pos = e.get("queue_position")
    where = f", queue position {pos}" if e.get("status") == "queued" and pos is not None else ""
    print(f"experiment {e['id']}: {e['status']} {100 * float(e.get('progress') or 0):5.1f} %{where}", flush=True)


class Client:
    """A connection to one gateway.

    ``url`` defaults to ``$RIG_GATEWAY_URL`` (else ``http://127.0.0.1:8080``) and ``token``
    to ``$RIG_GATEWAY_TOKEN`` (an API token from ``rig-gateway token create`` or the
    dashboard's account page). :meth:`login` signs in with a user name and password instead.
    Every refusal raises :class:`~rig_gateway.ProblemError`.
    """

    def __init__(self, url: Optional[str] = None, token: Optional[str] = None, timeout: float = 60.0) -> None:
        self.url = (url or os.environ.get("RIG_GATEWAY_URL") or "http://127.0.0.1:8080").rstrip("/")
        self.token = token if token is not None else os.environ.get("RIG_GATEWAY_TOKEN")
        self.timeout = timeout
        self._cookie: Optional[str] = None

    # -- plumbing -------------------------------------------------------------------------

    def _headers(self) -> dict[str, str]:
        h = {"accept": "application/json, application/problem+json"}
        if self.token:
            h["authorization"] = f"Bearer {self.token}"
        elif self._cookie:
            h["cookie"] = self._cookie
        return h

    def _open(self, method: str, path: str, body: Any = None, query: Optional[Mapping[str, Any]] = None,
              timeout: Optional[float] = None) -> Any:
        url = self.url + path
        if query:
            q = {k: (str(v).lower() if isinstance(v, bool) else v) for k, v in query.items() if v is not None}
            url += "?" + urllib.parse.urlencode(q)
        data = None
        headers = self._headers()
        if body is not None:
            data = json.dumps(body).encode()
            headers["content-type"] = "application/json"
        req = urllib.request.Request(url, data=data, method=method, headers=headers)
        try:
            return urllib.request.urlopen(req, timeout=timeout or self.timeout)
        except urllib.error.HTTPError as e:
            raise ProblemError.from_response(e.code, e.read(), method, url) from None

    def request(self, method: str, path: str, body: Any = None, query: Optional[Mapping[str, Any]] = None,
                timeout: Optional[float] = None) -> Any:
        """Any API call: ``path`` under the gateway (``/api/v1/rigs``); the decoded JSON reply
        (None for an empty one)."""
        with self._open(method, path, body, query, timeout) as r:
            raw = r.read()
        return json.loads(raw) if raw else None

    # -- accounts -------------------------------------------------------------------------

    def login(self, username: str, password: str) -> dict[str, Any]:
        """Signs in with a password (a session, as the dashboard's); returns who you are."""
        url = self.url + "/api/v1/auth/login"
        data = json.dumps({"username": username, "password": password}).encode()
        req = urllib.request.Request(url, data=data, method="POST", headers={"content-type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                cookie = r.headers.get("set-cookie", "")
                me: dict[str, Any] = json.loads(r.read())
        except urllib.error.HTTPError as e:
            raise ProblemError.from_response(e.code, e.read(), "POST", url) from None
        self._cookie = cookie.split(";", 1)[0]
        self.token = None
        return me

    def me(self) -> dict[str, Any]:
        """Who the credential belongs to: name, role, scopes."""
        return self.request("GET", "/api/v1/auth/me")  # type: ignore[no-any-return]

    # -- rigs and experiments -------------------------------------------------------------

    def rigs(self) -> list[dict[str, Any]]:
        """The rigs: state, payload, holder, queue."""
        r = self.request("GET", "/api/v1/rigs")
        return r["rigs"] if isinstance(r, dict) and "rigs" in r else r  # type: ignore[no-any-return]

    def submit(self, request: Optional[Mapping[str, Any]] = None, **fields: Any) -> dict[str, Any]:
        """Submits an experiment (the request's fields as a dict or keywords: ``rig``,
        ``controller``, ``gains``, ``trajectory``, ``payload``, ``duration_s``, ``pacing``...);
        returns the acceptance (``id``, ``status``, ``queue_position``, ``stability``)."""
        body = {**(request or {}), **fields}
        body.setdefault("rig", "sim")
        return self.request("POST", "/api/v1/experiments", body)  # type: ignore[no-any-return]

    def experiment(self, experiment_id: int) -> dict[str, Any]:
        """One experiment: status, progress, request, metrics, history."""
        return self.request("GET", f"/api/v1/experiments/{int(experiment_id)}")  # type: ignore[no-any-return]

    def experiments(self, **filters: Any) -> list[dict[str, Any]]:
        """Experiments you may see, newest first (filters: ``rig``, ``status``, ``owner``,
        ``since``, ``until``, ``limit``)."""
        r = self.request("GET", "/api/v1/experiments", query=filters)
        return r["items"] if isinstance(r, dict) else r  # type: ignore[no-any-return]

    def cancel(self, experiment_id: int) -> dict[str, Any]:
        """Cancels a queued or running experiment (a running one stops safely)."""
        return self.request("POST", f"/api/v1/experiments/{int(experiment_id)}/cancel")  # type: ignore[no-any-return]

    def wait(self, experiment_id: int, timeout: float = 900.0, progress: Progress = False,
             check: bool = True) -> dict[str, Any]:
        """Waits for an experiment to end (long-polling the gateway) and returns it.

        ``progress``: True prints status and progress about once a second, or a function
        called with the experiment each time. ``check``: raise
        :class:`~rig_gateway.ExperimentFailed` unless it succeeded.
        """
        deadline = time.monotonic() + timeout
        report = _print_progress if progress is True else (progress or None)
        while True:
            left = deadline - time.monotonic()
            step = 1.0 if report else min(30.0, max(left, 0.0))
            e = self.request("GET", f"/api/v1/experiments/{int(experiment_id)}",
                             query={"wait": round(max(min(step, left), 0.0), 3)}, timeout=step + self.timeout)
            if callable(report):
                report(e)
            if e["status"] in TERMINAL:
                if check and e["status"] != "succeeded":
                    raise ExperimentFailed(e)
                return e  # type: ignore[no-any-return]
            if time.monotonic() >= deadline:
                raise WaitTimeout(f"experiment {experiment_id} still {e['status']} after {timeout} s")

    def run(self, request: Optional[Mapping[str, Any]] = None, timeout: float = 900.0, progress: Progress = False,
            **fields: Any) -> dict[str, Any]:
        """:meth:`submit` then :meth:`wait`: the finished experiment."""
        accepted = self.submit(request, **fields)
        return self.wait(accepted["id"], timeout=timeout, progress=progress)

    # -- samples --------------------------------------------------------------------------

    def samples(self, experiment_id: int) -> Samples:
        """Every 500 Hz sample of a finished experiment as numpy arrays."""
        doc = self.request("GET", f"/api/v1/experiments/{int(experiment_id)}/samples", query={"format": "json"},
                           timeout=max(self.timeout, 300.0))
        return from_export(doc)

    def dataframe(self, experiment_id: int) -> Any:
        """The samples as a pandas DataFrame indexed by ``t`` (needs pandas)."""
        return self.samples(experiment_id).to_pandas()

    def download(self, experiment_id: int, path: Union[str, os.PathLike[str]], format: str = "csv") -> int:
        """Streams the samples to a file: ``csv``, ``json`` or ``mcap`` (Foxglove,
        PlotJuggler); returns the bytes written."""
        return self._save(f"/api/v1/experiments/{int(experiment_id)}/samples", {"format": format}, path)

    def download_session(self, booking_id: int, path: Union[str, os.PathLike[str]]) -> int:
        """Every run of a booked slot in one MCAP file; returns the bytes written."""
        return self._save(f"/api/v1/bookings/{int(booking_id)}/samples", {"format": "mcap"}, path)

    def _save(self, path: str, query: Mapping[str, Any], to: Union[str, os.PathLike[str]]) -> int:
        with self._open("GET", path, query=query, timeout=max(self.timeout, 300.0)) as r, open(to, "wb") as f:
            shutil.copyfileobj(r, f, 1 << 20)
            return f.tell()

    # -- live -----------------------------------------------------------------------------

    def stream(self, rig: str = "sim", experiment: Optional[int] = None, rate_hz: int = 500,
               timeout: float = 60.0) -> Generator[dict[str, Any], None, None]:
        """Live samples of a rig (``/api/v1/ws``), as dicts with TELEMETRY.md's fields.

        With ``experiment``, yields only that experiment's samples and stops when it has
        finished. At ``rate_hz`` below 500 the items are min/max windows. Raises
        :class:`TimeoutError` if nothing arrives for ``timeout`` seconds. Live telemetry is
        lossy by design: a gap in ``tick`` is a sample this client did not get in time (the
        stored record has them all: :meth:`samples`).
        """
        from websockets.sync.client import connect

        ws_url = self.url.replace("http://", "ws://", 1).replace("https://", "wss://", 1) + "/api/v1/ws"
        headers = {k: v for k, v in self._headers().items() if k in ("authorization", "cookie")}
        with connect(ws_url, additional_headers=headers, max_size=2**24) as ws:
            ws.send(json.dumps({"op": "subscribe", "rig": rig, "rate_hz": rate_hz, "events": experiment is not None}))
            while True:
                m = json.loads(ws.recv(timeout=timeout))
                kind = m.get("type")
                if kind == "error":
                    raise ProblemError(400, "validation", "Bad subscription", m.get("detail", ""), m.get("field"))
                if kind == "samples":
                    for s in m.get("samples") or m.get("windows") or []:
                        if experiment is None or s.get("experiment") == experiment:
                            yield s
                elif kind == "event" and experiment is not None and m.get("experiment") == experiment \
                        and m.get("event") == "finished":
                    return
