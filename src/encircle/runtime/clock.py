"""The node loop shared by the agents and the world, and their common machinery.

A node is a single-threaded state machine with three entry points:
``start(now)``, ``handle(key, payload, now)`` for each received message and
``poll(now) -> next wake time`` for its deadlines. :func:`run_node` drives it
from a real transport with the wall clock (``time.monotonic``);
:class:`~encircle.runtime.transport.LocalBus` drives it with a virtual clock.
Which of the two clocks of a run (lock-step or real time) is in force is a
matter of the world's logic, not of this loop.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .messages import (
    IDENTITY_REASONS,
    REJECT_REASONS,
    Message,
    Rejected,
    SequenceGuard,
    decode,
    encode,
    excerpt,
    key,
)
from .transport import Transport

if TYPE_CHECKING:
    from .keys import Keyring

__all__ = ["NodeBase", "NodeIO", "run_node"]

#: Longest sleep of the loop between checks, s (keeps shutdown responsive).
MAX_SLEEP = 0.05

#: Events a node keeps (and logs); the rest are counted by kind.
MAX_EVENTS = 2000

#: Refusals of each reason a node keeps as events (and logs); the rest are counted.
MAX_REFUSAL_RECORDS = 50


@dataclass
class NodeIO:
    """What a node (an agent or the world) is given besides its logic.

    Attributes
    ----------
    net : Transport
    boot : int
        Incarnation number (nanoseconds at start), written into every message.
    log : callable, optional
        Receives one line per event (default: stderr).
    keyring : Keyring, optional
        Sign every message sent and accept only messages signed by the
        sender they claim to be (a secured team).
    """

    net: Transport
    boot: int
    log: Callable[[str], None] | None = None
    keyring: Keyring | None = None


class NodeBase:
    """Sequencing, validation, counters and the event log of a node.

    Parameters
    ----------
    team : str
    src : int
        0 for the world, the vehicle number for an agent.
    io : NodeIO
        Its transport, incarnation, log and keys.
    """

    def __init__(self, team: str, src: int, io: NodeIO) -> None:
        net, boot, log, keyring = io.net, io.boot, io.log, io.keyring
        self.team = team
        self.src = src
        self.net = net
        self.boot = boot
        self.done = False
        self.guard = SequenceGuard()
        self.rejected: Counter[str] = Counter({r: 0 for r in REJECT_REASONS})
        self.refused_from: dict[str, Counter[str]] = {}
        #: Senders two sources spoke for (an identity conflict): no longer trusted.
        self.conflicted: set[int] = set()
        #: The run's last tick: no message is for a later one.
        self.last_tick = 2**63
        self.events: list[dict[str, Any]] = []
        self.events_dropped: Counter[str] = Counter()
        #: Messages of distrusted senders dropped unread (:meth:`ignores`).
        self.ignored = 0
        self._seq: dict[str, int] = {}
        self._log = log if log is not None else _stderr
        self._wall: Callable[[], float] = time.time
        self._now = 0.0
        self.keyring = keyring

    # ----------------------------------------------------------------- sending
    def send(self, kind: str, dest: int | str, tick: int, t: float, body: dict[str, Any]) -> None:
        """Publish a message of ``kind`` on ``encircle/<team>/<kind>/<dest>``."""
        k = key(self.team, kind, dest)
        seq = self._seq.get(k, 0) + 1
        self._seq[k] = seq
        msg = Message(kind, self.team, self.src, self.boot, seq, self._wall(), tick, t, body)
        payload = encode(msg)
        if self.keyring is not None:
            payload = self.keyring.seal(k, payload)
        self.net.publish(k, payload)

    # --------------------------------------------------------------- receiving
    def accept(self, key_expr: str, payload: bytes) -> Message | None:
        """Decode, validate, authenticate and sequence-check a message; count and log a
        rejection.

        In order: the size (before decoding), the schema, a replay or reordering of
        the current boot (cheap, before any signature check), on a secured node the
        signature against the sender the message claims to be, the tick, then the
        identity and freshness rules (:class:`~.messages.SequenceGuard`); only then is
        the message recorded as its sender's newest, so that no forgery moves the
        sender's freshness window.
        """
        msg: Message | None = None
        try:
            if self.keyring is None:
                msg = decode(payload, key_expr, self.team)
            else:
                from .keys import split_signed

                msg = decode(split_signed(payload), key_expr, self.team)
            if self.ignores(msg.src):
                # A sender no longer trusted: dropped before its signature costs a check.
                self.ignored += 1
                return None
            stale = self.guard.stale(key_expr, msg)
            if stale is not None:
                raise stale
            if self.keyring is not None:
                self._authenticate(key_expr, payload, msg)
            if msg.tick > self.last_tick or self.ahead(msg):
                # Refused before its sequence number is recorded: acting on it, or
                # recording it, would make the real messages of the next ticks look old.
                raise Rejected("ahead", f"tick {msg.tick} on {key_expr}")
            self.guard.check(key_expr, msg)
        except Rejected as exc:
            self.refuse(exc.reason, key_expr, str(exc), None if msg is None else msg.src)
            if exc.reason == "conflict" and msg is not None:
                self.on_conflict(msg.src)
            return None
        self.guard.record(key_expr, msg)
        return msg

    def _authenticate(self, key_expr: str, payload: bytes, msg: Message) -> None:
        from .keys import identity

        assert self.keyring is not None
        try:
            self.keyring.open(key_expr, payload, identity(msg.src))
        except ValueError as exc:
            raise Rejected(str(exc), f"{key_expr} claims {identity(msg.src)}") from None

    def refuse(self, reason: str, key_expr: str, detail: str, src: int | None = None) -> None:
        """Count a refused message and keep a bounded record of it.

        Every refusal is counted (``rejected``; and by the identity the message
        claims, ``refused_from``, for the refusals that say someone else speaks for
        it); the first :data:`MAX_REFUSAL_RECORDS` of each reason are also events and
        log lines, which keep a short excerpt of the key and the detail, never the
        input.
        """
        self.rejected[reason] += 1
        if src is not None and reason in (*IDENTITY_REASONS, "implausible"):
            from .keys import identity

            who = self.refused_from.setdefault(identity(src), Counter())
            who[reason] += 1
        if self.rejected[reason] <= MAX_REFUSAL_RECORDS:
            self.event("rejected", reason=reason, key=excerpt(key_expr), detail=excerpt(detail))

    def on_conflict(self, src: int) -> None:
        """Two sources speak for ``src``: record it (once); nodes also stop trusting it."""
        if src not in self.conflicted:
            self.conflicted.add(src)
            from .keys import identity

            self.event("identity_conflict", identity=identity(src))

    def ignores(self, src: int) -> bool:
        """Whether messages claiming ``src`` are dropped unread (a node's distrusted
        senders; none by default)."""
        return False

    def ahead(self, msg: Message) -> bool:
        """Whether ``msg`` is for a tick too far ahead of this node's (none by default)."""
        return False

    def event(self, what: str, **info: Any) -> None:
        """Record an event and log it as one line.

        At most :data:`MAX_EVENTS` are kept and logged; the others are counted by
        kind (``events_dropped``).
        """
        if len(self.events) >= MAX_EVENTS:
            self.events_dropped[what] += 1
            if sum(self.events_dropped.values()) == 1:
                self._log(f"[{self._who()}] events beyond {MAX_EVENTS} are counted only")
            return
        entry = {"event": what, "node": self.src, "at": round(self._now, 6), **info}
        self.events.append(entry)
        detail = " ".join(f"{k}={v}" for k, v in info.items())
        self._log(f"[{self._who()}] {what} {detail}".rstrip())

    def _who(self) -> str:
        return "world" if self.src == 0 else f"agent {self.src}"

    def summary(self) -> dict[str, Any]:
        """Counters of the node, JSON-ready."""
        rejected = Counter(self.rejected)
        dropped = getattr(self.net, "dropped", None)
        if dropped:
            # Refused by the transport before they reached the node (rate, size).
            rejected.update(dropped)
        return {
            "rejected": dict(rejected),
            "refused_from": {who: dict(c) for who, c in self.refused_from.items()},
            "conflicts": sorted(self.conflicted),
            "ignored": self.ignored,
            "events": self.events,
            "events_dropped": dict(self.events_dropped),
        }


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run_node(
    node: Any,
    net: Transport,
    limit: float | None = None,
    parent: int | None = None,
    tick: Callable[[float], None] | None = None,
) -> None:
    """Drive ``node`` from ``net`` with the wall clock until it is done.

    ``limit`` (s of wall-clock time) ends the loop regardless, and so does
    the disappearance of process ``parent`` (our parent pid changes when it
    dies), so that no process outlives its purpose. ``tick(now)`` runs once
    per turn of the loop (the world's checkpoints).
    """
    now = time.monotonic
    start = now()
    node.start(start)
    while not node.done:
        t = now()
        if limit is not None and t - start > limit:
            node.event("gave_up", after=round(t - start, 3))
            break
        if parent is not None and os.getppid() != parent:
            node.event("parent_gone", parent=parent)
            break
        wake = node.poll(t)
        if node.done:
            break
        timeout = min(max(wake - now(), 0.0), MAX_SLEEP) if math.isfinite(wake) else MAX_SLEEP
        item = net.receive(timeout)
        if item is not None:
            node.handle(item[0], item[1], now())
        if tick is not None:
            tick(now())


def write_json(path: str, data: dict[str, Any]) -> None:
    """Write ``data`` as indented JSON (the nodes' summaries)."""
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=1, default=float)
