"""A Zenoh router in one Python process, for machines where the official zenohd image
cannot be pulled: a session in router mode, configured by the same zenohd.json5.

    router.py -c CONFIG      serve until SIGTERM or SIGINT
    router.py --check        exit 0 when the router's TCP port (7447, or --port) accepts a
                             connection (the container's healthcheck)

It routes exactly as zenohd does (the same Rust library); it only lacks zenohd's plugins,
so `plugins_loading` is switched off and the REST API is not served.
"""

from __future__ import annotations

import argparse
import logging
import signal
import socket
import sys
import threading

ROUTER_PORT = 7447


def serve(config_path: str) -> None:
    """Run the router until a signal stops it."""
    import zenoh

    zenoh.init_log_from_env_or("info")
    config = zenoh.Config.from_file(config_path)
    config.insert_json5("plugins_loading/enabled", "false")
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())
    with zenoh.open(config) as session:
        logging.info("zenoh router %s up (%s)", session.info.zid(), config_path)
        stop.wait()


def port_open(port: int = ROUTER_PORT) -> bool:
    """Whether 127.0.0.1:`port` accepts a TCP connection."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=3):
            return True
    except OSError:
        return False


def main() -> int:
    """Parse the command line, then serve or check."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-c", "--config", help="zenohd JSON5 configuration")
    parser.add_argument("--check", action="store_true", help="healthcheck and exit")
    parser.add_argument("--port", type=int, default=ROUTER_PORT, help="port --check tries")
    args = parser.parse_args()
    if args.check:
        return 0 if port_open(args.port) else 1
    if not args.config:
        parser.error("-c CONFIG is required")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    serve(args.config)
    return 0


if __name__ == "__main__":
    sys.exit(main())
