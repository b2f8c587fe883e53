"""The FastAPI app of the sequencer, assembled: router, body limit, error handlers, API keys,
the intake gate, and a lifespan that starts the runtime (bus session, store, workers) and
closes it."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from rebartie.sequencer import api
from rebartie.sequencer.admission import IntakeGate
from rebartie.sequencer.console import mount_console
from rebartie.sequencer.runtime import Runtime
from rebartie.sequencer.security import ApiKeys
from rebartie.sequencer.settings import SequencerSettings
from rebartie.shared.errors import RebartieError

log = logging.getLogger(__name__)

FORM_OVERHEAD_BYTES = 1 << 20  # multipart boundaries, headers and the params field

DESCRIPTION = """Plans robotic rebar tying from a 3D scan.

Upload a scan to `POST /jobs`, follow `GET /jobs/{id}/events`, read the ordered tying poses
from `GET /jobs/{id}` and replay every stage with `rerun` on `GET /jobs/{id}/recording`.
The operator console (upload, live jobs, the 3D view, review, downloads) is served at `/`.
Metres and radians; poses are `{"position": [x, y, z], "quat_xyzw": [x, y, z, w]}`.
"""


def create_app(
    settings: SequencerSettings,
    make_runtime: Callable[[SequencerSettings], Runtime] = Runtime.connect,
) -> FastAPI:
    """The sequencer's app; `make_runtime` builds what it stands on when it starts."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        runtime = make_runtime(settings)
        runtime.start()
        app.state.runtime = runtime
        try:
            yield
        finally:
            runtime.close()

    app = FastAPI(
        title="rebartie sequencer",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        max_body_size=settings.max_upload_bytes + FORM_OVERHEAD_BYTES,
    )
    app.state.api_keys = ApiKeys.from_settings(settings)
    app.state.intake = IntakeGate(settings.intake_slots, settings.intake_wait_s)
    app.include_router(api.router)
    mount_console(app, settings)
    _add_error_handlers(app, settings)
    return app


def _add_error_handlers(app: FastAPI, settings: SequencerSettings) -> None:
    """Clear messages for too large bodies, malformed requests (one line, like every other
    refusal) and user errors; a 500 only for real bugs."""

    async def on_http_error(request: Request, error: StarletteHTTPException):
        if error.status_code == 413 and error.detail == "Content Too Large":
            limit = settings.max_upload_bytes
            detail = f"the upload exceeds the limit of {limit} bytes (REBARTIE_MAX_UPLOAD_BYTES)"
            return JSONResponse({"detail": detail}, status_code=413)
        return await http_exception_handler(request, error)

    async def on_bad_request(request: Request, error: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": api.validation_message(error.errors())}, status_code=422)

    async def on_user_error(request: Request, error: RebartieError) -> JSONResponse:
        return JSONResponse({"detail": str(error)}, status_code=400)

    async def on_bug(request: Request, error: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"detail": f"internal error: {type(error).__name__}"}, 500)

    app.add_exception_handler(StarletteHTTPException, on_http_error)
    app.add_exception_handler(RequestValidationError, on_bad_request)
    app.add_exception_handler(RebartieError, on_user_error)
    app.add_exception_handler(Exception, on_bug)
