"""A bus service for the dispatch tests, run as its own process through the product's
`serve()`: answers `rebartie/echo/work` (and its instance key) with the request's id and
its own instance name, after sleeping the request's `sleep_s`; it appends each id it starts
to the file `ECHO_STARTED` names, so a test can kill it mid-query.

    REBARTIE_INSTANCE=a REBARTIE_BUS__MODE=client REBARTIE_BUS__CONNECT='["tcp/..."]' \\
        ECHO_STARTED=/tmp/a.log python dispatch_echo_service.py
"""

from __future__ import annotations

import json
import os
import time

from rebartie.shared.service import ServiceSettings, serve

SERVICE = "echo"
KEY = "rebartie/echo/work"


def main() -> None:
    settings = ServiceSettings()
    started = os.environ["ECHO_STARTED"]

    def answer(payload: bytes) -> bytes:
        request = json.loads(payload)
        with open(started, "a") as log:
            log.write(f"{request['id']}\n")
        time.sleep(request["sleep_s"])
        return json.dumps({"id": request["id"], "instance": settings.instance}).encode()

    serve(settings, SERVICE, KEY, answer)


if __name__ == "__main__":
    main()
