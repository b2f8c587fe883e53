"""The queries this sequencer sent to each bus service instance, as `GET /bus` serves them.

The counts are the shared `Dispatcher`'s, per caller: each instance's answered queries on its
instance key (`Dispatcher.answered`), those outstanding now (`Dispatcher.outstanding`), and
the queries answered on the shared key (`Dispatcher.answered_shared`: fewer than two
instances served instance keys, so Zenoh picked the one). An instance that answered and has
gone since (killed, scaled down) stays listed with `alive` false, so the counts still add up
to the queries answered. `bus_queries` is the pure shaping; `read_counts` reads a dispatcher.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from pydantic import BaseModel

from rebartie.shared.dispatch import Dispatcher


class InstanceQueries(BaseModel):
    """One instance of a service: its key, whether its liveliness token is on the bus, and
    the queries this sequencer sent it on its instance key."""

    instance: str
    alive: bool
    answered: int
    outstanding: int


class ServiceQueries(BaseModel):
    """One bus service: its instances (sorted by name) and the queries answered on its
    shared key, by an instance Zenoh chose."""

    instances: list[InstanceQueries]
    answered_shared: int


class BusQueries(BaseModel):
    """Per service, the queries this sequencer sent each instance; `dispatched` false where
    the services run in this process (no bus, no counts)."""

    dispatched: bool
    services: dict[str, ServiceQueries]


@dataclass(frozen=True)
class ServiceCounts:
    """A dispatcher's counts for one service: answered and outstanding by instance, and
    answered on the shared key."""

    answered: dict[str, int] = field(default_factory=dict)
    outstanding: dict[str, int] = field(default_factory=dict)
    answered_shared: int = 0


def bus_queries(
    services: Iterable[str],
    alive: dict[str, list[str]],
    counts: dict[str, ServiceCounts] | None,
) -> BusQueries:
    """The `GET /bus` answer for `services` and every live one: each instance that is alive
    or was counted, with its counts (zero where none); `counts` None: not dispatched."""
    names = sorted(set(services) | set(alive))
    shaped = {}
    for name in names:
        found = (counts or {}).get(name, ServiceCounts())
        live = set(alive.get(name, ()))
        instances = sorted(live | set(found.answered) | set(found.outstanding))
        shaped[name] = ServiceQueries(
            instances=[
                InstanceQueries(
                    instance=instance,
                    alive=instance in live,
                    answered=found.answered.get(instance, 0),
                    outstanding=found.outstanding.get(instance, 0),
                )
                for instance in instances
            ],
            answered_shared=found.answered_shared,
        )
    return BusQueries(dispatched=counts is not None, services=shaped)


def read_counts(dispatcher: Dispatcher, services: Iterable[str]) -> dict[str, ServiceCounts]:
    """`dispatcher`'s counts now for each of `services`."""
    return {
        name: ServiceCounts(
            answered=dispatcher.answered(name),
            outstanding=dispatcher.outstanding(name),
            answered_shared=dispatcher.answered_shared(name),
        )
        for name in services
    }
