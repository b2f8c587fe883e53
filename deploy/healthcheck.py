"""Container healthcheck: exit 0 when this container's service is up, 1 otherwise.

    healthcheck.py bus SERVICE   this container's liveliness token for SERVICE is on the bus
                                 (`rebartie/alive/SERVICE/<instance>`: the service has opened
                                 its session, reached the router and declared its queryable)
    healthcheck.py http PATH     the sequencer's HTTP API answers GET PATH with 200

Settings come from the same `REBARTIE_*` environment as the service itself.
"""

from __future__ import annotations

import socket
import sys
import urllib.request

BUS_TIMEOUT_MS = 3000


def bus_alive(service: str) -> bool:
    """Whether a liveliness token of `service` from this container is on the bus."""
    from rebartie.shared.bus import alive_services, open_session
    from rebartie.shared.service import ServiceSettings

    settings = ServiceSettings()
    bus = settings.bus.model_copy(update={"connect_timeout_ms": BUS_TIMEOUT_MS})
    session = open_session(bus)
    try:
        instances = alive_services(session, timeout_s=BUS_TIMEOUT_MS / 1000).get(service, [])
    finally:
        session.close()
    # the service's instance name is `<hostname>-<pid>` unless REBARTIE_INSTANCE names it
    prefix = f"{socket.gethostname()}-"
    return any(name == settings.instance or name.startswith(prefix) for name in instances)


def http_ok(path: str) -> bool:
    """Whether the sequencer on this container answers GET `path` with 200."""
    from rebartie.sequencer.settings import SequencerSettings

    url = f"http://127.0.0.1:{SequencerSettings().port}{path}"
    with urllib.request.urlopen(url, timeout=5) as response:
        return response.status == 200


def main(argv: list[str]) -> int:
    """Run the check named by `argv` (see the module docstring)."""
    if len(argv) != 2 or argv[0] not in ("bus", "http"):
        print(__doc__, file=sys.stderr)
        return 2
    kind, target = argv
    try:
        healthy = bus_alive(target) if kind == "bus" else http_ok(target)
    except Exception as error:  # any failure to check is "unhealthy", with the reason
        print(f"unhealthy: {type(error).__name__}: {error}", file=sys.stderr)
        return 1
    print("healthy" if healthy else f"unhealthy: no {kind} answer for {target}")
    return 0 if healthy else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
