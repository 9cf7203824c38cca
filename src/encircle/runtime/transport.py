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
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..errors import ScenarioError
from .config import SECURE_PROTOCOLS, Faults, is_loopback
from .messages import MAX_PAYLOAD, MAX_RATE

__all__ = [
    "FAULT_STREAM",
    "GONE",
    "FaultyTransport",
    "LocalBus",
    "LocalTransport",
    "Security",
    "Transport",
    "ZenohTransport",
    "acl_rules",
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

    def announce(self, key_expr: str) -> None: ...

    def watch(self, key_expr: str) -> None: ...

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


#: Prefix of the pseudo key a transport delivers when a watched liveliness
#: token disappears (its process died or closed its session).
GONE = "@gone/"


def acl_rules(team: str, publishers: Mapping[str, Iterable[str]]) -> dict[str, Any]:
    """Zenoh access control letting each identity publish only its own key expressions.

    Every peer enforces these on what it receives (in peer-to-peer there is
    no router to do it for the team): identity ``name`` (its certificate's
    common name) may put and declare liveliness tokens on
    ``publishers[name]`` only; anyone of the team may subscribe; everything
    else from the network is denied.
    """
    root = f"encircle/{team}/**"
    rules: list[dict[str, Any]] = [
        {
            "id": "send",
            "messages": ["put", "delete", "declare_subscriber", "liveliness_token",
                         "declare_liveliness_subscriber", "liveliness_query"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [root],
        },
        {
            "id": "listen",
            "messages": ["declare_subscriber", "declare_liveliness_subscriber",
                         "liveliness_query"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [root],
        },
    ]  # fmt: skip
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for n, (name, keys) in enumerate(sorted(publishers.items())):
        rules.append(
            {
                "id": f"publish-{n}",
                "messages": ["put", "liveliness_token"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": list(keys),
            }
        )
        subjects.append({"id": f"peer-{n}", "cert_common_names": [name]})
        policies.append({"rules": ["send", "listen", f"publish-{n}"], "subjects": [f"peer-{n}"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


@dataclass(frozen=True)
class Security:
    """How a :class:`ZenohTransport` protects its links.

    Attributes
    ----------
    ca, key, cert : str
        PEM files for mutual TLS (the team authority, this process's key and certificate).
    acl : dict or None
        Zenoh ``access_control`` settings (:func:`acl_rules`).
    """

    ca: str
    key: str
    cert: str
    acl: dict[str, Any] | None = None


class ZenohTransport:
    """A Zenoh peer session with explicit endpoints.

    Parameters
    ----------
    listen : iterable of str
        Endpoints to listen on (e.g. ``tcp/127.0.0.1:7447``); agents use an
        ephemeral loopback port so that peers can connect directly.
    connect : iterable of str
        Endpoints to connect to (the world's).
    security : Security, optional
        Mutual TLS (every ``tls/`` or ``quic/`` link authenticates both
        ends against the team authority) and access control.
    base : str, optional
        A Zenoh configuration file (JSON5) that the settings above are laid over;
        multicast scouting stays off unless it says otherwise, and a setting that
        would expose the team beyond what the options allow (:func:`exposure`) is
        refused.
    insecure : bool
        Allow what :func:`exposure` finds (the caller warns).
    rate : float
        Most messages per second taken on each subscription (:data:`~.messages.MAX_RATE`).

    Raises
    ------
    ScenarioError
        When the session cannot be opened (a port in use, an unreachable
        endpoint, a bad configuration), in one line.
    """

    def __init__(
        self,
        listen: Iterable[str],
        connect: Iterable[str],
        security: Security | None = None,
        base: str | None = None,
        insecure: bool = False,
        rate: float = MAX_RATE,
    ) -> None:
        import zenoh

        listen, connect = list(listen), list(connect)
        conf = zenoh_config(listen, connect, security, base)
        if not insecure:
            refuse_exposure(exposure(conf, secured=security is not None))
        try:
            self._session: Any = zenoh.open(conf)
        except zenoh.ZError as exc:
            where = ", ".join(listen) or "(none)"
            raise ScenarioError(
                "--listen", f"cannot open a Zenoh session listening on {where}: {_first(exc)}"
            ) from None
        self._inbox: queue.SimpleQueue[Received] = queue.SimpleQueue()
        self._subs: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._tokens: list[Any] = []
        self._rate = rate
        #: Messages refused before they reach the node, by reason (``rate``, ``oversize``).
        self.dropped: Counter[str] = Counter()

    def _receiver(self, key_expr: str) -> Callable[[Any], None]:
        """The callback of one subscription: the size limit and a token bucket of
        ``rate`` messages per second (burst ``rate / 10``) in front of the node's inbox,
        before any decoding or signature check (Zenoh's thread runs it)."""
        kind = key_expr.split("/")[2] if key_expr.count("/") >= 3 else ""
        limit = MAX_PAYLOAD.get(kind, max(MAX_PAYLOAD.values()))
        burst = max(self._rate / 10.0, 1.0)
        bucket = [burst, time.monotonic()]
        inbox, dropped, rate = self._inbox, self.dropped, self._rate

        def on_sample(sample: Any) -> None:
            now = time.monotonic()
            tokens = min(burst, bucket[0] + (now - bucket[1]) * rate)
            bucket[1] = now
            if tokens < 1.0:
                bucket[0] = tokens
                dropped["rate"] += 1
                return
            bucket[0] = tokens - 1.0
            payload = sample.payload
            if len(payload) > limit:
                dropped["oversize"] += 1
                return
            inbox.put((str(sample.key_expr), bytes(payload.to_bytes())))

        return on_sample

    def subscribe(self, key_expr: str) -> None:
        self._subs.append(self._session.declare_subscriber(key_expr, self._receiver(key_expr)))

    def announce(self, key_expr: str) -> None:
        """Declare a liveliness token: peers watching it see it vanish when we die."""
        self._tokens.append(self._session.liveliness().declare_token(key_expr))

    def watch(self, key_expr: str) -> None:
        """Deliver ``(GONE + key_expr, b"")`` when the liveliness token ``key_expr`` vanishes."""
        import zenoh

        def on_change(sample: Any) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._inbox.put((GONE + str(sample.key_expr), b""))

        self._subs.append(
            self._session.liveliness().declare_subscriber(key_expr, on_change, history=True)
        )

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
        for tok in self._tokens:
            tok.undeclare()
        for sub in self._subs:
            sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        self._session.close()


def _setting(conf: Any, path: str) -> Any:
    """A setting of a Zenoh configuration as JSON data (``None`` when unset)."""
    try:
        return json.loads(conf.get_json(path))
    except Exception:  # zenoh raises its own error for an unknown path
        return None


def _endpoints(value: Any) -> list[str]:
    """The endpoints of a ``listen``/``connect`` setting (a list, or one list per mode)."""
    if isinstance(value, str):
        return [value]
    if isinstance(value, list):
        return [str(v) for v in value]
    if isinstance(value, dict):
        return [ep for v in value.values() for ep in _endpoints(v)]
    return []


def exposure(conf: Any, secured: bool) -> list[str]:
    """The settings of a Zenoh configuration that expose a team beyond loopback, each as
    ``"setting = value"`` (empty when there is none).

    Without keys: multicast scouting on (the session would connect to any peer that
    answers on the LAN), a listen or connect endpoint off loopback, and any plugin (the
    REST plugin listens on every interface). With keys: an endpoint whose protocol keys
    do not secure (anything but ``tls/`` and ``quic/``).
    """
    found: list[str] = []
    for path in ("listen/endpoints", "connect/endpoints"):
        for ep in _endpoints(_setting(conf, path)):
            proto = ep.partition("/")[0]
            if secured and proto not in SECURE_PROTOCOLS:
                found.append(f"{path} = {ep!r} (keys secure tls/ and quic/ links only)")
            elif not secured and not is_loopback(ep):
                found.append(f"{path} = {ep!r} (off loopback)")
    if secured:
        return found
    scouting = _setting(conf, "scouting/multicast/enabled")
    if scouting is True or (isinstance(scouting, dict) and any(scouting.values())):
        found.append(f"scouting/multicast/enabled = {json.dumps(scouting)}")
    plugins = _setting(conf, "plugins")
    if isinstance(plugins, dict) and plugins:
        found.append(f"plugins = {sorted(plugins)}")
    return found


def zenoh_config(
    listen: list[str], connect: list[str], security: Security | None, base: str | None
) -> Any:
    """The Zenoh configuration of a session: ``base`` (a file) or peer mode, multicast
    scouting off unless the file sets it, the endpoints given, and TLS and access
    control when ``security`` is given.

    Raises
    ------
    ScenarioError
        When the file cannot be read or Zenoh refuses a setting, in one line.
    """
    import zenoh

    try:
        conf = zenoh.Config.from_file(base) if base else zenoh.Config()
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise ScenarioError("--zenoh-config", f"cannot use {base!r}: {_first(exc)}") from None
    try:
        if not base:
            conf.insert_json5("mode", json.dumps("peer"))
        if not base or _setting(conf, "scouting/multicast/enabled") is None:
            conf.insert_json5("scouting/multicast/enabled", "false")
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        if security is not None:
            tls = {
                "root_ca_certificate": security.ca,
                "listen_private_key": security.key,
                "listen_certificate": security.cert,
                "connect_private_key": security.key,
                "connect_certificate": security.cert,
                "enable_mtls": True,
                "verify_name_on_connect": True,
            }
            conf.insert_json5("transport/link/tls", json.dumps(tls))
            if security.acl is not None:
                conf.insert_json5("access_control", json.dumps(security.acl))
    except zenoh.ZError as exc:
        raise ScenarioError("--zenoh-config", f"rejected by Zenoh: {_first(exc)}") from None
    return conf


def refuse_exposure(widened: list[str]) -> None:
    """Refuse, in one line naming the first, settings that :func:`exposure` found."""
    if widened:
        raise ScenarioError(
            "--zenoh-config",
            f"refusing {widened[0]}: the runtime listens and connects on loopback only, "
            "with multicast scouting off, unless keys secure every link (pass --keys, "
            "or --insecure to allow it)",
        )


def file_exposure(
    path: str, listen: Iterable[str], connect: Iterable[str], secured: bool
) -> list[str]:
    """:func:`exposure` of a session on a Zenoh configuration file with the endpoints
    given (empty when the file cannot be used: opening the session then says why)."""
    try:
        return exposure(zenoh_config(list(listen), list(connect), None, path), secured)
    except ScenarioError:
        return []


def _first(exc: BaseException) -> str:
    """The first line of an error (Zenoh's carry a multi-line context)."""
    text = str(exc).strip() or exc.__class__.__name__
    return text.splitlines()[0]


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

    def announce(self, key_expr: str) -> None:
        return None  # a LocalBus test removes a node with LocalBus.detach

    def watch(self, key_expr: str) -> None:
        return None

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

    def announce(self, key_expr: str) -> None:
        self.inner.announce(key_expr)

    def watch(self, key_expr: str) -> None:
        self.inner.watch(key_expr)

    def close(self) -> None:
        self.inner.close()


def fault_rng(seed: int, src: int) -> np.random.Generator:
    """The fault generator of sender ``src`` (0 is the world)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(FAULT_STREAM, src)))
