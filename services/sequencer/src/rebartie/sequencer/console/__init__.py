"""The operator console: a web page served by the sequencer at `/`, for the people on site.

Plain HTML, CSS and JavaScript modules in `static/` (no build step, nothing from the
internet), calling the job API like any client: upload a scan with its params, follow
the jobs live, look at a job in the Rerun web viewer, review its nodes (skip, approve)
and download the plan and the recording. The page holds no secret: with API keys
configured it asks the operator for one and sends it as a bearer token; the console's
files are open, every job call is checked as usual.

Routes: `/` the page, `/console/*` its files, `/console/viewer/{re_viewer.js,
re_viewer_bg.wasm}` the web viewer of the installed rerun-sdk (viewer_assets.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, FastAPI, Header, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from rebartie.sequencer.console.viewer_assets import VIEWER_FILES, ViewerAssets
from rebartie.sequencer.settings import SequencerSettings

STATIC_DIR = Path(__file__).parent / "static"
MEDIA_TYPES = {".js": "text/javascript", ".wasm": "application/wasm"}
CACHE_A_DAY = {"Cache-Control": "public, max-age=86400"}
# the page only talks to its own origin; the viewer's wasm needs compiling
SECURITY_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self' 'wasm-unsafe-eval'; "
        "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
        "connect-src 'self'; worker-src 'self' blob:; frame-ancestors 'self'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}

router = APIRouter(include_in_schema=False)


@router.get("/")
def console_page() -> FileResponse:
    """The console's page."""
    return FileResponse(STATIC_DIR / "index.html", headers=SECURITY_HEADERS)


@router.get("/console/viewer/{name}")
async def viewer_file(
    name: str, request: Request, accept_encoding: Annotated[str, Header()] = ""
) -> FileResponse:
    """A file of the Rerun web viewer (the wasm gzipped where the browser takes it)."""
    if name not in VIEWER_FILES:
        raise HTTPException(404, f"no viewer file {name}")
    assets: ViewerAssets = request.app.state.viewer_assets
    gzipped = name.endswith(".wasm") and "gzip" in accept_encoding
    path = await run_in_threadpool(assets.path, name, gzipped)
    headers = CACHE_A_DAY | ({"Content-Encoding": "gzip"} if gzipped else {})
    return FileResponse(path, media_type=MEDIA_TYPES[Path(name).suffix], headers=headers)


class ConsoleFiles(StaticFiles):
    """The console's static files, with the page's security headers."""

    async def get_response(self, path, scope):
        response = await super().get_response(path, scope)
        response.headers.update(SECURITY_HEADERS)
        return response


def mount_console(app: FastAPI, settings: SequencerSettings) -> None:
    """Serve the console on `app` (viewer files cached under the data dir)."""
    app.state.viewer_assets = ViewerAssets(settings.data_dir / "viewer")
    app.include_router(router)
    app.mount("/console", ConsoleFiles(directory=STATIC_DIR), name="console")
