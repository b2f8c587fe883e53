"""Zenoh access control as deployed: deploy/zenoh/acl-router.json5 opened as it is (only
its listen endpoint and users file moved to the test's), clients logging in through
`BusSettings.config_file` like the services do. A service's own key is served; a service
serving another's key, or publishing job events, is not heard; a wrong password gets no
session at all.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import zenoh

from rebartie.shared.bus import BusError, BusSettings, open_session, request

pytestmark = pytest.mark.reliability

ROUTER_CONFIG = Path(__file__).parents[2] / "deploy" / "zenoh" / "acl-router.json5"
USERS = {"perception": "perception-pw-0123", "pose_sampler": "sampler-pw-4567"}
USERS |= {"sequencer": "sequencer-pw-89ab", "monitor": "monitor-pw-cdef"}


@pytest.fixture
def router(tmp_path, new_port):
    """A session opened from the deployed router config, listening on loopback."""
    users = tmp_path / "users"
    users.write_text("".join(f"{user}:{password}\n" for user, password in USERS.items()))
    config = zenoh.Config.from_file(str(ROUTER_CONFIG))
    endpoint = f"tcp/127.0.0.1:{new_port()}"
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users)))
    session = zenoh.open(config)
    yield endpoint
    session.close()


@pytest.fixture
def login(router, tmp_path):
    """Opens a client session as `user` through a client config file, as a service does."""
    sessions = []

    def open_as(user: str, password: str | None = None) -> zenoh.Session:
        client_file = tmp_path / f"{user}.json5"
        auth = {"user": user, "password": password or USERS[user]}
        client_file.write_text(json.dumps({"transport": {"auth": {"usrpwd": auth}}}))
        bus = BusSettings(mode="client", connect=[router], config_file=client_file)
        bus = bus.model_copy(update={"connect_timeout_ms": 2000})
        sessions.append(open_session(bus))
        return sessions[-1]

    yield open_as
    for session in sessions:
        session.close()


def _serve(session: zenoh.Session, key: str, answer: bytes):
    return session.declare_queryable(key, lambda query: query.reply(query.key_expr, answer))


def test_each_service_is_heard_on_its_own_keys_only(login):
    perception = login("perception")
    sampler = login("pose_sampler")
    sequencer = login("sequencer")
    served = [
        _serve(perception, "rebartie/perception/nodes", b"nodes"),
        _serve(perception, "rebartie/pose_sampler/sample", b"forged pose"),  # not its key
    ]
    heard: dict[str, list[bytes]] = {"pose_sampler": [], "monitor": []}
    watchers = [  # the sampler may not watch job events; a monitor may
        session.declare_subscriber(
            "rebartie/jobs/*/events",
            lambda sample, n=name: heard[n].append(sample.payload.to_bytes()),
        )
        for name, session in (("pose_sampler", sampler), ("monitor", login("monitor")))
    ]
    time.sleep(1.0)  # declarations reach the router
    assert request(sequencer, "rebartie/perception/nodes", b"?", timeout_s=5.0) == b"nodes"
    with pytest.raises(BusError, match="no answer"):
        request(sequencer, "rebartie/pose_sampler/sample", b"?", timeout_s=2.0)
    sequencer.put("rebartie/jobs/0/events", b"event")
    wait = time.monotonic() + 5.0
    while not heard["monitor"] and time.monotonic() < wait:
        time.sleep(0.05)
    assert heard == {"pose_sampler": [], "monitor": [b"event"]}
    for declared in [*served, *watchers]:
        declared.undeclare()


def test_a_wrong_password_gets_no_session(login):
    with pytest.raises(BusError, match="cannot open the Zenoh session"):
        login("sequencer", "not-the-password")


def test_an_unreadable_config_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(BusError, match="cannot load the Zenoh config"):
        BusSettings(config_file=bad).zenoh_config()
