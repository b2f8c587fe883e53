"""The Rerun web viewer's files (`re_viewer.js`, `re_viewer_bg.wasm`), taken from the
installed rerun-sdk so that the console works offline and the viewer matches the SDK that
wrote the recordings.

The wheel either ships them as `rerun/web_viewer.zip` or embeds them in its native module,
which only hands them out through its own web server; then that server is started once in
a child process on a free loopback port, the files are copied, and it is stopped. Copies
live in `<cache dir>/<rerun version>/`, the wasm also gzipped (43 MB -> about a third).
"""

from __future__ import annotations

import gzip
import shutil
import socket
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import httpx
import rerun

from rebartie.shared.errors import RebartieError

VIEWER_FILES = ("re_viewer.js", "re_viewer_bg.wasm")
SERVE_VIEWER = (  # the child: rerun's own web server, until it is stopped
    "import sys, time, rerun as rr; "
    "rr.serve_web_viewer(web_port=int(sys.argv[1]), open_browser=False); time.sleep(600)"
)
START_TIMEOUT_S = 60.0


class ViewerAssetsError(RebartieError):
    """The installed rerun-sdk did not give up its web viewer."""


class ViewerAssets:
    """The viewer's files under `cache_dir`, copied from rerun-sdk on first use."""

    def __init__(self, cache_dir: Path) -> None:
        self.folder = cache_dir / rerun.__version__
        self._lock = threading.Lock()

    def path(self, name: str, gzipped: bool = False) -> Path:
        """The file `name` (one of VIEWER_FILES), or its `.gz` copy (the wasm only)."""
        if name not in VIEWER_FILES:
            raise KeyError(name)
        with self._lock:
            if not all((self.folder / file).is_file() for file in VIEWER_FILES):
                self._copy_from_sdk()
        return self.folder / (f"{name}.gz" if gzipped else name)

    def _copy_from_sdk(self) -> None:
        """Fill the folder (via a temporary one, so that a half copy is never served)."""
        self.folder.parent.mkdir(parents=True, exist_ok=True)
        partial = self.folder.with_name(f"{self.folder.name}.partial-{time.time_ns()}")
        partial.mkdir()
        try:
            archive = Path(rerun.__file__).parent / "web_viewer.zip"
            files = _from_archive(archive) if archive.is_file() else _from_viewer_server()
            for name, data in files.items():
                (partial / name).write_bytes(data)
            wasm = files["re_viewer_bg.wasm"]
            (partial / "re_viewer_bg.wasm.gz").write_bytes(gzip.compress(wasm, 6, mtime=0))
            shutil.rmtree(self.folder, ignore_errors=True)
            partial.rename(self.folder)
        finally:
            shutil.rmtree(partial, ignore_errors=True)


def _from_archive(archive: Path) -> dict[str, bytes]:
    """The viewer's files from the wheel's `web_viewer.zip`."""
    with zipfile.ZipFile(archive) as bundle:
        names = {Path(name).name: name for name in bundle.namelist()}
        missing = [file for file in VIEWER_FILES if file not in names]
        if missing:
            raise ViewerAssetsError(f"{archive} lacks {', '.join(missing)}")
        return {file: bundle.read(names[file]) for file in VIEWER_FILES}


def _from_viewer_server() -> dict[str, bytes]:
    """The viewer's files from rerun's own web server, run briefly in a child process."""
    port = _free_port()
    child = subprocess.Popen(
        [sys.executable, "-c", SERVE_VIEWER, str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        return {file: _fetch(f"http://127.0.0.1:{port}/{file}", child) for file in VIEWER_FILES}
    finally:
        child.kill()
        child.wait(10)


def _fetch(url: str, child: subprocess.Popen) -> bytes:
    """The body at `url`, retried while the child's server starts."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline and child.poll() is None:
        try:
            response = httpx.get(url, timeout=30.0)
            if response.status_code == 200:
                return response.content
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise ViewerAssetsError(f"rerun's web viewer server gave no {url.rsplit('/', 1)[-1]}")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]
