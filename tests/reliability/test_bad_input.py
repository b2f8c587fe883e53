"""Bad input against the real stack: every broken scan and every broken request gets a 4xx
with a message, or a job that fails with a reason; never a 5xx, a hang, or a dead process.
After the whole corpus every process is still up and a good scan is still planned.
"""

from __future__ import annotations

import io
import pathlib
import pickle

import httpx
import numpy as np
import pytest

from rebartie.sequencer.jobs import new_job_id

pytestmark = pytest.mark.reliability

PLY_HEAD = "ply\nformat {fmt} 1.0\nelement vertex {n}\n{props}end_header\n"
XYZ_PROPS = "property float x\nproperty float y\nproperty float z\n"


def _ply(n: int, body: bytes, fmt: str = "binary_little_endian", props: str = XYZ_PROPS):
    return PLY_HEAD.format(fmt=fmt, n=n, props=props).encode() + body


def _npz(**arrays) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


class _TouchOnLoad:
    """Unpickling this creates `marker`: proof that a loader ran a pickle."""

    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def _pickle_npz(marker: pathlib.Path) -> bytes:
    points = np.empty(3, dtype=object)
    points[:] = [_TouchOnLoad(marker)] * 3
    assert pickle.dumps(points)  # the payload really is a pickle
    return _npz(points=points)


def _line_points() -> np.ndarray:
    t = np.linspace(0.0, 1.0, 5000)
    return np.stack([t - 0.5, np.ones_like(t), np.zeros_like(t)], axis=1)


def _wall_points() -> np.ndarray:
    """A flat wall 1 m in front of the camera, with noise: no rebar at all."""
    rng = np.random.default_rng(3)
    x, z = rng.uniform(-0.5, 0.5, (2, 20_000))
    return np.stack([x, 1.0 + rng.normal(0, 0.002, x.size), z], axis=1)


def refused_scans(stack, good: np.ndarray, marker: pathlib.Path) -> dict[str, tuple[str, bytes]]:
    """Scans the intake must refuse (422, or 413 over the size limit): case -> file."""
    rng = np.random.default_rng(0)
    good = np.asarray(good, np.float32)
    max_points, max_bytes = stack.max_points, stack.max_upload_bytes
    return {
        "empty file": ("empty.ply", b""),
        "empty PLY": ("none.ply", _ply(0, b"")),
        "NaN coordinates": ("nan.xyz", b"nan nan nan\n" * 50),
        "Inf coordinates": ("inf.ply", _ply(3, np.full((3, 3), np.inf, "<f4").tobytes())),
        "a few NaN among good points": ("some-nan.xyz", b"nan 0 0\n" + b"0.1 1 0.2\n" * 99),
        "truncated PLY body": ("cut.ply", _ply(1000, good[:10].tobytes())),
        "PLY header lies about the count": ("lie.ply", _ply(10**9, good.tobytes())),
        "PLY header without z": ("noz.ply", _ply(5, b"\0" * 40, props="property float x\n")),
        "PLY header never ends": ("open.ply", b"ply\nformat ascii 1.0\n" + b"comment x\n" * 9000),
        "ASCII PLY with words": ("words.ply", _ply(2, b"a b c\nd e f\n", fmt="ascii")),
        "binary garbage as PLY": ("garbage.ply", rng.bytes(20_000)),
        "binary garbage as PCD": ("garbage.pcd", rng.bytes(20_000)),
        "binary garbage as NPZ": ("garbage.npz", rng.bytes(20_000)),
        "XYZ with two columns": ("two.xyz", b"1 2\n3 4\n"),
        "unknown extension": ("scan.stl", good.tobytes()),
        "no extension": ("scan", good.tobytes()),
        "pickle inside an .npz": ("pickle.npz", _pickle_npz(marker)),
        "NPZ without points": ("nopoints.npz", _npz(xyz=good)),
        "NPZ points of the wrong shape": ("shape.npz", _npz(points=good[:, :2])),
        "colours above 1": ("bright.npz", _npz(points=good, colors=np.full_like(good, 7.0))),
        "colours below 0": ("dark.npz", _npz(points=good, colors=-np.ones_like(good))),
        "colours of another length": ("short.npz", _npz(points=good, colors=good[:5])),
        "more points than the limit": (
            "many.npz",
            _npz(points=np.zeros((max_points + 1, 3), np.float32)),
        ),
        "a file over the upload limit": ("big.xyz", b"0.1 1.0 0.2\n" * (max_bytes // 12 + 1)),
    }


def failing_scans() -> dict[str, tuple[str, bytes]]:
    """Readable scans no plan can come from: accepted, then the job fails with a reason."""
    return {
        "one point": ("one.xyz", b"0.1 1.0 0.2\n"),
        "three points": ("three.xyz", b"0 1 0\n0.1 1 0\n0 1 0.1\n"),
        "all points on a line": ("line.npz", _npz(points=_line_points())),
        "all points at one spot": ("spot.npz", _npz(points=np.ones((5000, 3)))),
        "a scan with no rebar": ("wall.npz", _npz(points=_wall_points())),
    }


def _post(stack, name: str, content: bytes, params: str | None = None) -> httpx.Response:
    headers = {"Authorization": f"Bearer {stack.api_key}"}
    form = {} if params is None else {"params": params}
    files = {"scan": (name, content)}
    return httpx.post(f"{stack.url}/jobs", files=files, data=form, headers=headers, timeout=60)


def _refusal(response: httpx.Response) -> str:
    """The message of a 4xx refusal (AssertionError for anything else)."""
    assert 400 <= response.status_code < 500, (response.status_code, response.text[:300])
    detail = response.json()["detail"]
    assert isinstance(detail, str) and len(detail) > 5, detail
    return detail


def test_broken_scans_are_refused_or_fail_with_a_reason(
    stack, good_scan, make_grid, tmp_path, record_property
):
    marker = tmp_path / "the-pickle-ran"
    refused, failed = {}, {}
    for case, (name, data) in refused_scans(stack, make_grid(points=2000)[0], marker).items():
        response = _post(stack, name, data)
        refused[case] = (response.status_code, _refusal(response))
    job_ids = {
        case: _post(stack, name, data, '{"n_samples": 2}').json()["id"]
        for case, (name, data) in failing_scans().items()
    }
    for case, job_id in job_ids.items():
        job = stack.final(job_id)
        assert job["status"] == "failed", (case, job)
        assert job["error"]["code"] and job["error"]["message"], (case, job["error"])
        failed[case] = f"{job['error']['code']}: {job['error']['message']}"
    assert not marker.exists(), "a pickle in an upload was unpickled"
    assert refused["a file over the upload limit"][0] == 413
    assert "exceed the limit" in refused["more points than the limit"][1]
    assert all(p.alive for p in stack.processes.values()), "a bad scan killed a process"
    assert stack.final(stack.submit(good_scan)["id"])["status"] == "succeeded"
    tried = len(refused) + len(failed)
    record_property("bad_scans_tried", tried)
    record_property("bad_scans_refused_4xx", len(refused))
    record_property("bad_scans_failed_with_reason", len(failed))
    for case, outcome in {**refused, **failed}.items():
        print(f"  {case}: {outcome}")


def broken_requests(stack) -> dict[str, tuple[str, str, dict]]:
    """Requests the API must refuse: case -> (method, path, httpx arguments)."""
    scan = {"scan": ("g.xyz", b"0 1 0\n0.1 1 0\n")}
    unknown = new_job_id()
    requests = {
        "no scan field": ("POST", "/jobs", {"data": {"params": "{}"}}),
        "scan sent as a form value": ("POST", "/jobs", {"data": {"scan": "0 1 0"}}),
        "a JSON body": ("POST", "/jobs", {"json": {"scan": "0 1 0"}}),
        "params not JSON": ("POST", "/jobs", {"files": scan, "data": {"params": "{oops"}}),
        "params a list": ("POST", "/jobs", {"files": scan, "data": {"params": "[1, 2]"}}),
        "params with an unknown key": (
            "POST",
            "/jobs",
            {"files": scan, "data": {"params": '{"speed": 3}'}},
        ),
        "n_samples out of range": (
            "POST",
            "/jobs",
            {"files": scan, "data": {"params": '{"n_samples": 100000}'}},
        ),
        "a non-unit quaternion": (
            "POST",
            "/jobs",
            {"files": scan, "data": {"params": json_pose()}},
        ),
        "an idempotency key too long": (
            "POST",
            "/jobs",
            {"files": scan, "headers": {"Idempotency-Key": "k" * 300}},
        ),
        "listing with limit 0": ("GET", "/jobs?limit=0", {}),
        "listing with an unknown status": ("GET", "/jobs?status=lost", {}),
        "listing with a text offset": ("GET", "/jobs?offset=ten", {}),
        "events of an unknown job, bad Last-Event-ID": (
            "GET",
            f"/jobs/{unknown}/events",
            {"headers": {"Last-Event-ID": "-4"}},
        ),
    }
    for suffix in ("", "/events", "/recording"):
        requests[f"unknown id: GET{suffix or ' job'}"] = ("GET", f"/jobs/{unknown}{suffix}", {})
    requests["unknown id: cancel"] = ("POST", f"/jobs/{unknown}/cancel", {})
    tricks = [
        "..%2F..%2Fetc%2Fpasswd",
        "%2e%2e",
        unknown.upper(),
        f"{unknown}.rrd",
        f"{unknown}%00",
        "a" * 5000,
        "%20" + unknown,
        "*",
        f"{unknown[:31]}g",
    ]
    for number, trick in enumerate(tricks):
        label = f"path trick {number} {trick[:40]!r}"
        requests[f"{label}: job"] = ("GET", f"/jobs/{trick}", {})
        requests[f"{label}: recording"] = ("GET", f"/jobs/{trick}/recording", {})
    return requests


def json_pose() -> str:
    return '{"camera_to_robot": {"position": [0, 0, 0], "quat_xyzw": [0, 0, 0, 3]}}'


def test_broken_requests_get_4xx_with_a_message(stack, record_property):
    headers = {"Authorization": f"Bearer {stack.api_key}"}
    outcomes = {}
    with httpx.Client(base_url=stack.url, timeout=30) as http:
        for case, (method, path, kwargs) in broken_requests(stack).items():
            kwargs = {**kwargs, "headers": {**headers, **kwargs.get("headers", {})}}
            response = http.request(method, path, **kwargs)
            if response.status_code == 404 and "detail" not in response.text:
                outcomes[case] = 404  # no such route: starlette's plain 404 is a refusal too
                continue
            _refusal(response)
            outcomes[case] = response.status_code
    assert not any(name.startswith(("..", "passwd")) for name in _files(stack.data_dir))
    record_property("bad_requests_tried", len(outcomes))
    record_property("bad_requests_refused_4xx", sum(400 <= c < 500 for c in outcomes.values()))
    for case, code in outcomes.items():
        print(f"  {case}: {code}")


def _files(root: pathlib.Path) -> list[str]:
    return [path.name for path in root.rglob("*")]


def test_a_scan_named_with_a_path_is_stored_under_its_job_id(stack, make_grid):
    points = np.asarray(make_grid(points=2000)[0])
    data = "".join(f"{x} {y} {z}\n" for x, y, z in points).encode()
    response = _post(stack, "../../../../tmp/evil.xyz", data, '{"n_samples": 2}')
    assert response.status_code == 202
    job = response.json()
    assert job["scan"]["name"] == "evil.xyz"
    assert (stack.data_dir / "scans" / f"{job['id']}.xyz").read_bytes() == data
    assert stack.final(job["id"])["status"] in ("succeeded", "failed")
