"""Replica-aware dispatch: a query goes to the instance of a service with the fewest
queries outstanding from this caller, and is sent elsewhere when its instance goes.

Every instance serves its service's shared key (`rebartie/<service>/<verb>`) and its own
instance key beside it (`bus.instance_key`: `<shared key>/<instance>`), and announces
itself with its liveliness token `rebartie/alive/<service>/<instance>`. Zenoh alone
routes a query on the shared key to one replica by distance, not load (issue 15: one
replica did all the work), so a caller that knows the replicas addresses them itself:

- a query goes to the least busy instance by this caller's count of outstanding queries
  (ties: the one sent fewer queries so far, then by name), on its instance key;
- `idle` names the instances with nothing outstanding, for a caller that splits its work;
- when an instance's token goes (killed, cut off), its outstanding queries are cancelled
  and sent to another instance with the time they have left; a query that ends early
  with no answer is sent elsewhere too. A caller gets one answer per query, never two;
- with fewer than two instances serving instance keys (one replica, or replicas of an
  older version), a query goes to the shared key exactly as before (`bus.request`).

An instance counts as serving its instance key when Zenoh's routing says a queryable
matches it (a querier's matching status), so a replica that serves only the shared key is
never addressed directly. Counts are per caller: two sequencers do not see each other's.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable

import zenoh

from rebartie.shared.bus import ALIVE_PREFIX, BusError, instance_key, request

log = logging.getLogger(__name__)

# a query ending this close to its timeout timed out; earlier, its instance went away
TIMEOUT_SHARE = 0.9

LivenessListener = Callable[[str, str, bool], None]


class LivenessWatch:
    """The service instances whose liveliness tokens (`rebartie/alive/<service>/<instance>`)
    are on the bus now, kept by a liveliness subscriber (history included); listeners are
    told of each change `(service, instance, alive)` on Zenoh's thread and must not block."""

    def __init__(self, session: zenoh.Session) -> None:
        self._alive: dict[str, set[str]] = {}
        self._listeners: list[LivenessListener] = []
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._subscriber = session.liveliness().declare_subscriber(
            f"{ALIVE_PREFIX}/**", self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) < 4:
            return
        service, instance = parts[2], "/".join(parts[3:])
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            instances = self._alive.setdefault(service, set())
            if alive:
                instances.add(instance)
            else:
                instances.discard(instance)
            self._changed.notify_all()
            listeners = list(self._listeners)
        for listener in listeners:
            listener(service, instance, alive)

    def add_listener(self, listener: LivenessListener) -> None:
        """Call `listener(service, instance, alive)` on every later change."""
        with self._lock:
            self._listeners.append(listener)

    def alive(self) -> dict[str, list[str]]:
        """Every live service with its instances."""
        with self._lock:
            return {name: sorted(found) for name, found in self._alive.items() if found}

    def instances(self, service: str) -> list[str]:
        """The live instances of `service`, sorted."""
        with self._lock:
            return sorted(self._alive.get(service, ()))

    def missing(self, services: tuple[str, ...] | list[str]) -> list[str]:
        """Those of `services` with no live instance."""
        alive = self.alive()
        return [name for name in services if name not in alive]

    def wait_alive(self, service: str, timeout_s: float) -> bool:
        """Whether `service` has a live instance now or within `timeout_s` seconds."""
        with self._changed:
            return self._changed.wait_for(lambda: bool(self._alive.get(service)), timeout_s)

    def close(self) -> None:
        """Stop watching."""
        self._subscriber.undeclare()


class Dispatcher:
    """Sends queries to the least busy instance of a service (see the module docstring)."""

    def __init__(self, session: zenoh.Session, watch: LivenessWatch) -> None:
        self._session = session
        self._watch = watch
        self._lock = threading.Lock()
        self._outstanding: dict[tuple[str, str], list[zenoh.CancellationToken]] = {}
        self._sent: Counter[tuple[str, str]] = Counter()
        self._answered: Counter[tuple[str, str]] = Counter()
        self._answered_shared: Counter[str] = Counter()  # by service, on the shared key
        self._queriers: dict[tuple[str, str], zenoh.Querier] = {}  # (key, instance)
        watch.add_listener(self._on_liveliness)

    def request(self, service: str, key: str, payload: bytes, timeout_s: float) -> bytes:
        """The first answer to `payload` on `key` from an instance of `service`.

        Raises `BusError` as `bus.request` does: an error reply (with its payload), no
        answer within `timeout_s`, or (payload None, before the timeout) every instance
        it was sent to went away.
        """
        deadline = time.monotonic() + timeout_s
        tried: list[str] = []
        while True:
            taken = self._take(service, key, tried)
            if taken is None and not tried:
                shared_answer = request(self._session, key, payload, timeout_s)
                with self._lock:
                    self._answered_shared[service] += 1
                return shared_answer
            if taken is None:
                raise BusError(f"every instance of {service} went away mid-query: {tried}")
            instance, cancel = taken
            try:
                answer = self._ask(key, instance, payload, deadline, cancel)
            finally:
                self._release(service, instance, cancel)
            if answer is not None:
                with self._lock:
                    self._answered[(service, instance)] += 1
                return answer
            log.warning("%s %s went away mid-query; sending it elsewhere", service, instance)
            tried.append(instance)

    def idle(self, service: str, key: str) -> list[str]:
        """The instances of `service` serving instance keys with no query outstanding from
        this caller; empty with fewer than two such instances (nothing to spread over)."""
        with self._lock:
            direct = self._direct(service, key)
            if len(direct) < 2:
                return []
            return [name for name in direct if not self._outstanding.get((service, name))]

    def answered(self, service: str) -> dict[str, int]:
        """How many queries each instance of `service` answered for this caller (directly)."""
        with self._lock:
            return {name: n for (found, name), n in self._answered.items() if found == service}

    def answered_shared(self, service: str) -> int:
        """How many queries to `service` this caller sent to the shared key (fewer than two
        instances serving instance keys) that were answered, by whichever instance."""
        with self._lock:
            return self._answered_shared[service]

    def outstanding(self, service: str) -> dict[str, int]:
        """How many queries this caller has outstanding at each instance of `service` now
        (instance keys only)."""
        with self._lock:
            return {
                name: len(cancels)
                for (found, name), cancels in self._outstanding.items()
                if found == service and cancels
            }

    def close(self) -> None:
        """Undeclare the queriers kept for matching status."""
        with self._lock:
            queriers, self._queriers = list(self._queriers.values()), {}
        for querier in queriers:
            querier.undeclare()

    def _take(
        self, service: str, key: str, tried: list[str]
    ) -> tuple[str, zenoh.CancellationToken] | None:
        """The least busy instance to send to and its query's cancellation token, counted
        as outstanding; None for the shared key (first try) or no instance left."""
        with self._lock:
            direct = self._direct(service, key)
            if not tried and len(direct) < 2:
                return None
            candidates = [name for name in direct if name not in tried]
            if not candidates:
                return None
            instance = min(candidates, key=lambda name: self._load(service, name))
            cancel = zenoh.CancellationToken()
            self._outstanding.setdefault((service, instance), []).append(cancel)
            self._sent[(service, instance)] += 1
            return instance, cancel

    def _load(self, service: str, instance: str) -> tuple[int, int, str]:
        """The order instances are chosen in: outstanding, then sent, then name."""
        outstanding = len(self._outstanding.get((service, instance), ()))
        return outstanding, self._sent[(service, instance)], instance

    def _direct(self, service: str, key: str) -> list[str]:
        """The live instances of `service` that Zenoh routes their instance key to (under
        the lock)."""
        return [name for name in self._watch.instances(service) if self._serves(key, name)]

    def _serves(self, key: str, instance: str) -> bool:
        """Whether a queryable matches `instance`'s instance key of `key` (under the lock)."""
        querier = self._queriers.get((key, instance))
        if querier is None:
            querier = self._session.declare_querier(instance_key(key, instance))
            self._queriers[(key, instance)] = querier
        status = querier.matching_status
        # a MatchingStatus at run time, though zenoh's stubs type it bool
        return bool(getattr(status, "matching", status))

    def _ask(
        self,
        key: str,
        instance: str,
        payload: bytes,
        deadline: float,
        cancel: zenoh.CancellationToken,
    ) -> bytes | None:
        """`instance`'s answer; None if it went away (cancelled, or ended early unanswered)."""
        left = deadline - time.monotonic()
        if left <= 0:
            raise BusError(f"no answer from {key} in time (its instances went away)")
        start = time.monotonic()
        replies = self._session.get(
            instance_key(key, instance),
            payload=payload,
            timeout=left,
            target=zenoh.QueryTarget.BEST_MATCHING,
            congestion_control=zenoh.CongestionControl.BLOCK,
            cancellation_token=cancel,
        )
        for reply in replies:
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            error_payload = reply.err.payload.to_bytes() if reply.err is not None else b""
            raise BusError(f"{key} ({instance}) answered with an error", payload=error_payload)
        if not cancel.is_cancelled and time.monotonic() - start >= TIMEOUT_SHARE * left:
            raise BusError(f"no answer from {key} ({instance}) within {left:g} s")
        return None

    def _release(self, service: str, instance: str, cancel: zenoh.CancellationToken) -> None:
        """No longer outstanding."""
        with self._lock:
            self._outstanding[(service, instance)].remove(cancel)

    def _on_liveliness(self, service: str, instance: str, alive: bool) -> None:
        """A gone instance: cancel its outstanding queries (their callers send them on)."""
        if alive:
            return
        with self._lock:
            cancels = list(self._outstanding.get((service, instance), ()))
            gone = [k for k in self._queriers if k[1] == instance and _service_of(k[0]) == service]
            queriers = [self._queriers.pop(k) for k in gone]
        for cancel in cancels:
            cancel.cancel()
        for querier in queriers:
            querier.undeclare()


def _service_of(key: str) -> str:
    """The service of a key `rebartie/<service>/<verb>`."""
    parts = key.split("/")
    return parts[1] if len(parts) > 1 else ""
