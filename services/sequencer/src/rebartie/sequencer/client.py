"""A small HTTP client of the job API: submit a scan, follow its events, fetch the result.

Every failure is a `RebartieError` with the server's message (or why the server could not
be reached), so `rebartie submit` prints one line, never a traceback.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import httpx

from rebartie.shared.errors import RebartieError

FINAL_STATUSES = ("succeeded", "failed", "cancelled")


class ApiError(RebartieError):
    """The sequencer refused a request, or could not be reached."""


class SequencerClient:
    """Calls the job API at `url` (e.g. http://127.0.0.1:8000), with `api_key` as the
    bearer token when the sequencer requires one."""

    def __init__(self, url: str, timeout_s: float = 30.0, api_key: str | None = None) -> None:
        self.url = url.rstrip("/")
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._http = httpx.Client(base_url=self.url, timeout=timeout_s, headers=headers)

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def _send(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """One request; ApiError for a refusal (with the server's detail) or no answer."""
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.TransportError as error:
            raise ApiError(
                f"cannot reach the sequencer at {self.url} ({error}); "
                "is `rebartie sequencer` or `rebartie serve` running?"
            ) from None
        if response.status_code >= 400:
            raise ApiError(f"{method} {path}: {response.status_code} {_detail(response)}")
        return response

    def submit(
        self,
        scan: str | Path,
        params: dict | None = None,
        idempotency_key: str | None = None,
        intrinsics: str | Path | None = None,
    ) -> dict:
        """Queue a job for the scan file `scan` (a depth image with its camera file
        `intrinsics`); the job as the API shows it."""
        paths = {"scan": Path(scan)} | ({"intrinsics": Path(intrinsics)} if intrinsics else {})
        for path in paths.values():
            if not path.is_file():
                raise ApiError(f"{path}: no such file")
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        form = {"params": json.dumps(params)} if params else {}
        with ExitStack() as stack:
            files = {
                field: (path.name, stack.enter_context(path.open("rb")))
                for field, path in paths.items()
            }
            return self._send("POST", "/jobs", files=files, data=form, headers=headers).json()

    def job(self, job_id: str) -> dict:
        """The job `job_id`."""
        return self._send("GET", f"/jobs/{job_id}").json()

    def cancel(self, job_id: str) -> dict:
        """Ask to cancel the job `job_id`."""
        return self._send("POST", f"/jobs/{job_id}/cancel").json()

    def ready(self) -> dict:
        """The readiness report (raises ApiError while not ready)."""
        return self._send("GET", "/readyz").json()

    def events(self, job_id: str, read_timeout_s: float = 120.0) -> Iterator[dict]:
        """The job's events, as they come, until it ends."""
        timeout = httpx.Timeout(10.0, read=read_timeout_s)
        try:
            with self._http.stream("GET", f"/jobs/{job_id}/events", timeout=timeout) as stream:
                if stream.status_code >= 400:
                    stream.read()
                    raise ApiError(f"events of {job_id}: {stream.status_code} {_detail(stream)}")
                for data in _sse_data(stream.iter_lines()):
                    yield json.loads(data)
        except httpx.TransportError as error:
            raise ApiError(f"lost the event stream of job {job_id}: {error}") from None

    def download_recording(self, job_id: str, path: str | Path) -> Path:
        """Save the job's `.rrd` recording to `path`."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(self._send("GET", f"/jobs/{job_id}/recording").content)
        return path


def _detail(response: httpx.Response) -> str:
    """The `detail` of an error response, or its text."""
    try:
        detail = response.json().get("detail", response.text)
    except (ValueError, AttributeError):
        return response.text[:500]
    return detail if isinstance(detail, str) else json.dumps(detail)[:500]


def _sse_data(lines: Iterator[str]) -> Iterator[str]:
    """The `data` of each event of a text/event-stream."""
    data: list[str] = []
    for line in lines:
        if not line:
            if data:
                yield "\n".join(data)
            data = []
        elif line.startswith("data:"):
            data.append(line[5:].lstrip())
    if data:
        yield "\n".join(data)
