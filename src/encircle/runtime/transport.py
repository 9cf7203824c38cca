"""Publish/subscribe transports: Zenoh, an in-memory bus for tests, and fault injection.

A transport moves opaque payloads on key expressions. Nodes (agents, the
world) never block inside a callback: received messages are queued and the
node's loop handles them one at a time, so a node's logic is single-threaded
whatever the middleware does.

* :class:`ZenohTransport`: a Zenoh session in peer mode, multicast scouting
  off, explicit endpoints (loopback by default). ``zenoh`` is imported here
  only, so ``import encircle`` does not need it.
* :class:`LocalBus` / :class:`LocalTransport`: the same interface in one
  process, delivering in publication order under a virtual clock; used to
  test the agents' and the world's logic deterministically.
* :class:`FaultyTransport`: wraps either one and drops, duplicates or delays
  data messages with seeded draws.
"""

from __future__ import annotations

import heapq
import json
import math
import queue
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any, Protocol

import numpy as np

from .config import Faults

__all__ = [
    "FAULT_STREAM",
    "FaultyTransport",
    "LocalBus",
    "LocalTransport",
    "Transport",
    "ZenohTransport",
    "key_matches",
]

#: First spawn-key entry of the fault generators (trials use ``(trial,)``).
FAULT_STREAM = 2**31

#: Message types that faults apply to (``hello`` and ``clock`` are the control plane).
DATA_TYPES = ("obs", "state", "cmd")

Received = tuple[str, bytes]


class Transport(Protocol):
    """What a node needs from the middleware."""

    def publish(self, key_expr: str, payload: bytes) -> None: ...

    def subscribe(self, key_expr: str) -> None: ...

    def receive(self, timeout: float) -> Received | None: ...

    def flush(self, now: float) -> float: ...

    def close(self) -> None: ...


def key_matches(pattern: str, key_expr: str) -> bool:
    """Zenoh-style match: ``*`` is one segment, ``**`` any number of segments."""
    pat = pattern.split("/")
    key = key_expr.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(key)
        if pat[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(key) + 1))
        if j == len(key):
            return False
        return (pat[i] == "*" or pat[i] == key[j]) and match(i + 1, j + 1)

    return match(0, 0)


class ZenohTransport:
    """A Zenoh peer session with explicit endpoints.

    Parameters
    ----------
    listen : iterable of str
        Endpoints to listen on (e.g. ``tcp/127.0.0.1:7447``); agents use an
        ephemeral loopback port so that peers can connect directly.
    connect : iterable of str
        Endpoints to connect to (the world's).
    """

    def __init__(self, listen: Iterable[str], connect: Iterable[str]) -> None:
        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        self._session: Any = zenoh.open(conf)
        self._inbox: queue.SimpleQueue[Received] = queue.SimpleQueue()
        self._subs: list[Any] = []
        self._pubs: dict[str, Any] = {}

    def _on_sample(self, sample: Any) -> None:
        self._inbox.put((str(sample.key_expr), bytes(sample.payload.to_bytes())))

    def subscribe(self, key_expr: str) -> None:
        self._subs.append(self._session.declare_subscriber(key_expr, self._on_sample))

    def publish(self, key_expr: str, payload: bytes) -> None:
        pub = self._pubs.get(key_expr)
        if pub is None:
            pub = self._pubs[key_expr] = self._session.declare_publisher(key_expr)
        pub.put(payload)

    def receive(self, timeout: float) -> Received | None:
        try:
            return self._inbox.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None

    def flush(self, now: float) -> float:
        return math.inf

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        self._session.close()


class LocalBus:
    """An in-memory message bus with a virtual clock (for tests).

    Nodes are attached with :meth:`attach`; :meth:`run` delivers queued
    messages in publication order and, when none is pending, advances the
    virtual time to the earliest time any node asked to be woken at.
    """

    def __init__(self) -> None:
        self.now = 0.0
        self._pending: deque[Received] = deque()
        self._endpoints: list[LocalTransport] = []
        self._nodes: list[tuple[Any, LocalTransport]] = []
        self.tap: list[Received] = []

    def transport(self) -> LocalTransport:
        ep = LocalTransport(self)
        self._endpoints.append(ep)
        return ep

    def attach(self, node: Any) -> None:
        """Run ``node`` (with ``net``, ``start``, ``handle``, ``poll``, ``done``) on this bus."""
        net = node.net
        while not isinstance(net, LocalTransport):
            net = net.inner  # unwrap a FaultyTransport
        self._nodes.append((node, net))
        node.start(self.now)

    def detach(self, node: Any) -> None:
        """Remove a node as if its process had been killed (no goodbye)."""
        for k, (other, net) in enumerate(self._nodes):
            if other is node:
                del self._nodes[k]
                net.closed = True
                self._endpoints.remove(net)
                return

    def inject(self, key_expr: str, payload: bytes) -> None:
        """Publish a raw payload as an outsider would."""
        self._pending.append((key_expr, payload))

    def _publish(self, key_expr: str, payload: bytes) -> None:
        self._pending.append((key_expr, payload))

    def run(
        self,
        until: Callable[[], bool],
        max_time: float = 1e6,
        hook: Callable[[float], None] | None = None,
    ) -> None:
        """Deliver and advance virtual time until ``until()`` or ``max_time``.

        ``hook(now)`` runs after every delivery and every advance of the clock
        (tests use it to kill, restart or inject).
        """
        while not until() and self.now <= max_time:
            while self._pending:
                key_expr, payload = self._pending.popleft()
                self.tap.append((key_expr, payload))
                for node, net in list(self._nodes):
                    if not node.done and any(key_matches(p, key_expr) for p in net.patterns):
                        node.handle(key_expr, payload, self.now)
                if hook is not None:
                    hook(self.now)
            wake = math.inf
            for node, _ in list(self._nodes):
                if not node.done:
                    wake = min(wake, node.poll(self.now))
            if self._pending:
                continue
            if until() or math.isinf(wake):
                break
            self.now = max(self.now, wake)
            if hook is not None:
                hook(self.now)


class LocalTransport:
    """One node's endpoint on a :class:`LocalBus`."""

    def __init__(self, bus: LocalBus) -> None:
        self.bus = bus
        self.patterns: list[str] = []
        self.closed = False

    def subscribe(self, key_expr: str) -> None:
        self.patterns.append(key_expr)

    def publish(self, key_expr: str, payload: bytes) -> None:
        if not self.closed:
            self.bus._publish(key_expr, payload)

    def receive(self, timeout: float) -> Received | None:
        raise NotImplementedError("a LocalBus pushes messages to its nodes")

    def flush(self, now: float) -> float:
        return math.inf

    def close(self) -> None:
        self.closed = True


class FaultyTransport:
    """Seeded loss, duplication and delay of data messages on top of a transport.

    Each published data message (types in :data:`DATA_TYPES`, read from the
    key expression) draws three uniforms, in this order: loss, duplicate,
    delay; a lost message is never sent, a duplicated one is sent twice, a
    delayed one is released by :meth:`flush` ``delay_time`` seconds later.
    The draws do not depend on timing, so for the same sequence of
    publications the same messages are affected.
    """

    def __init__(
        self, inner: Transport, faults: Faults, rng: np.random.Generator, now: Callable[[], float]
    ) -> None:
        self.inner = inner
        self.faults = faults
        self.rng = rng
        self.now = now
        self.counts = {"lost": 0, "duplicated": 0, "delayed": 0}
        self._held: list[tuple[float, int, str, bytes]] = []
        self._order = 0

    def publish(self, key_expr: str, payload: bytes) -> None:
        parts = key_expr.split("/")
        if len(parts) < 3 or parts[2] not in DATA_TYPES:
            self.inner.publish(key_expr, payload)
            return
        f = self.faults
        lose, dup, late = self.rng.random(3)
        if lose < f.loss:
            self.counts["lost"] += 1
            return
        copies = 2 if dup < f.duplicate else 1
        if copies == 2:
            self.counts["duplicated"] += 1
        if late < f.delay:
            self.counts["delayed"] += 1
            for _ in range(copies):
                self._order += 1
                heapq.heappush(
                    self._held, (self.now() + f.delay_time, self._order, key_expr, payload)
                )
            return
        for _ in range(copies):
            self.inner.publish(key_expr, payload)

    def flush(self, now: float) -> float:
        """Send the delayed messages that are due; return the next release time."""
        while self._held and self._held[0][0] <= now:
            _, _, key_expr, payload = heapq.heappop(self._held)
            self.inner.publish(key_expr, payload)
        return self._held[0][0] if self._held else math.inf

    def subscribe(self, key_expr: str) -> None:
        self.inner.subscribe(key_expr)

    def receive(self, timeout: float) -> Received | None:
        return self.inner.receive(timeout)

    def close(self) -> None:
        self.inner.close()


def fault_rng(seed: int, src: int) -> np.random.Generator:
    """The fault generator of sender ``src`` (0 is the world)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(FAULT_STREAM, src)))
