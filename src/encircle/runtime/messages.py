"""The runtime's wire format: versioned JSON messages, their validation and sequence checks.

Every message is one UTF-8 JSON object (schema version :data:`SCHEMA_VERSION`,
documented in ``docs/runtime.md``) with a common header

``schema``
    schema version (int);
``type``
    ``"hello"``, ``"obs"``, ``"state"``, ``"cmd"`` or ``"clock"``;
``team``
    the team name, which must also be the second segment of the key expression;
``src``
    the sender: vehicle number 1..N, or 0 for the world;
``boot``
    the sender's incarnation (wall-clock nanoseconds at its start), so a
    restarted process is told apart from a replay of its old messages;
``seq``
    per-sender, per-key sequence number, strictly increasing within a boot;
``stamp``
    sender's wall-clock time at publication, s since the Unix epoch;
``tick``, ``t``
    controller tick index k and the virtual time :math:`t_k`, s.

and a body per type (sizes and finiteness are checked):

========  ==================================================================
``hello``  ``ready`` (bool): the agent hears all its in-neighbours
``obs``    ``pose`` [x, y, theta]; leaders also ``meas`` [x, y] (the held
           noisy measurement (32)) and ``target`` {``r``, ``v``: [2],
           ``theta``, ``omega``} (Assumption 3: measured velocity and heading)
``state``  ``r_vv``, ``R``, ``u`` (the input of the previous tick), all [2];
           leaders also ``xc`` and ``meas`` [2] (filter state and measurement)
``cmd``    ``v``, ``omega`` (float), ``u``, ``R`` [2]; leaders ``xc`` [2]
``clock``  ``done`` (bool): the world's progress; ``done`` ends the run
========  ==================================================================

Anything else is rejected with a reason from :data:`REJECT_REASONS`, counted,
logged and never acted on.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, TypeGuard

__all__ = [
    "REJECT_REASONS",
    "SCHEMA_VERSION",
    "Message",
    "Rejected",
    "SequenceGuard",
    "decode",
    "encode",
    "key",
]

SCHEMA_VERSION = 1

#: Why a message can be refused (the keys of every node's rejection counter).
REJECT_REASONS = (
    "malformed",  # not JSON, not an object, missing or mistyped header or body field
    "version",  # schema version other than SCHEMA_VERSION
    "size",  # a vector of the wrong length
    "nonfinite",  # NaN or infinity in a number
    "team",  # another team's prefix or team field
    "sender",  # src does not match the key expression
    "replayed",  # sequence number already seen (duplicate or replay)
    "out_of_order",  # sequence number below the newest one seen
)

TYPES = ("hello", "obs", "state", "cmd", "clock")
WORLD_TYPES = ("obs", "clock")
_TEAM = re.compile(r"^[A-Za-z0-9_-]{1,64}$")

#: Vector fields of each body and their lengths; ``None`` marks optional ones.
_VECTORS: dict[str, dict[str, tuple[int, bool]]] = {
    "hello": {},
    "obs": {"pose": (3, True), "meas": (2, False)},
    "state": {
        "r_vv": (2, True),
        "R": (2, True),
        "u": (2, True),
        "xc": (2, False),
        "meas": (2, False),
    },
    "cmd": {"u": (2, True), "R": (2, True), "xc": (2, False)},
    "clock": {},
}
_SCALARS: dict[str, tuple[str, ...]] = {
    "hello": (),
    "obs": (),
    "state": (),
    "cmd": ("v", "omega"),
    "clock": (),
}
_FLAGS: dict[str, tuple[str, ...]] = {
    "hello": ("ready",),
    "obs": (),
    "state": (),
    "cmd": (),
    "clock": ("done",),
}


def valid_team(team: str) -> bool:
    """Whether ``team`` may be a key-expression segment (letters, digits, ``-``, ``_``)."""
    return bool(_TEAM.match(team))


def key(team: str, kind: str, src: int | str) -> str:
    """The key expression ``encircle/<team>/<kind>/<src>``."""
    return f"encircle/{team}/{kind}/{src}"


class Rejected(ValueError):
    """A message refused by :func:`decode` or a :class:`SequenceGuard`."""

    def __init__(self, reason: str, detail: str) -> None:
        assert reason in REJECT_REASONS
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True)
class Message:
    """A validated message: header fields and the body as a mapping."""

    type: str
    team: str
    src: int
    boot: int
    seq: int
    stamp: float
    tick: int
    t: float
    body: dict[str, Any] = field(default_factory=dict)

    def vec(self, name: str) -> list[float] | None:
        """A vector field of the body, or ``None`` when absent."""
        value = self.body.get(name)
        return None if value is None else list(value)


def encode(msg: Message) -> bytes:
    """Serialise a message (the JSON of schema version 1)."""
    obj = {
        "schema": SCHEMA_VERSION,
        "type": msg.type,
        "team": msg.team,
        "src": msg.src,
        "boot": msg.boot,
        "seq": msg.seq,
        "stamp": msg.stamp,
        "tick": msg.tick,
        "t": msg.t,
        **msg.body,
    }
    return json.dumps(obj, separators=(",", ":"), allow_nan=True).encode()


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_num(value: Any) -> TypeGuard[int | float]:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise Rejected("nonfinite", f"field {name!r} is {value!r}")


def decode(payload: bytes, key_expr: str, team: str) -> Message:
    """Parse and validate one message received on ``key_expr``.

    Checks, in order: JSON object, schema version, header types, key
    expression ``encircle/<team>/<type>/<src>`` against our team and the
    header, body fields (types, vector sizes, finiteness).

    Raises
    ------
    Rejected
        With the reason (one of :data:`REJECT_REASONS`).
    """
    parts = key_expr.split("/")
    if len(parts) != 4 or parts[0] != "encircle":
        raise Rejected("team", f"key {key_expr!r} is not under encircle/{team}/")
    if parts[1] != team:
        raise Rejected("team", f"key {key_expr!r} belongs to team {parts[1]!r}, not {team!r}")
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise Rejected("malformed", f"not JSON ({exc.__class__.__name__})") from None
    if not isinstance(obj, dict):
        raise Rejected("malformed", f"got a JSON {type(obj).__name__}, expected an object")
    if obj.get("schema") != SCHEMA_VERSION:
        version = obj.get("schema")
        raise Rejected("version", f"schema version {version!r}, expected {SCHEMA_VERSION}")
    kind = obj.get("type")
    if kind not in TYPES:
        raise Rejected("malformed", f"type {kind!r}, expected one of {', '.join(TYPES)}")
    for name, check in (("src", _is_int), ("boot", _is_int), ("seq", _is_int), ("tick", _is_int)):
        if not check(obj.get(name)):
            raise Rejected("malformed", f"header field {name!r} is {obj.get(name)!r}")
    for name in ("stamp", "t"):
        if not _is_num(obj.get(name)):
            raise Rejected("malformed", f"header field {name!r} is {obj.get(name)!r}")
        _finite(name, float(obj[name]))
    if obj.get("team") != team:
        raise Rejected("team", f"team field {obj.get('team')!r}, expected {team!r}")
    if parts[2] != kind:
        raise Rejected("malformed", f"a {kind!r} message on key {key_expr!r}")
    if kind in WORLD_TYPES:
        # The world (src 0) addresses these; the key's last segment is the receiver.
        if obj["src"] != 0:
            raise Rejected("sender", f"a {kind!r} message from src {obj['src']}, expected 0")
    elif parts[3] != str(obj["src"]):
        raise Rejected("sender", f"src {obj['src']} on key {key_expr!r}")
    body: dict[str, Any] = {}
    for name, (size, required) in _VECTORS[kind].items():
        value = obj.get(name)
        if value is None:
            if required:
                raise Rejected("malformed", f"{kind} message without field {name!r}")
            continue
        if not isinstance(value, list) or not all(_is_num(x) for x in value):
            raise Rejected("malformed", f"field {name!r} is not a list of numbers")
        if len(value) != size:
            raise Rejected("size", f"field {name!r} has {len(value)} entries, expected {size}")
        for x in value:
            _finite(name, float(x))
        body[name] = [float(x) for x in value]
    for name in _SCALARS[kind]:
        value = obj.get(name)
        if not _is_num(value):
            raise Rejected("malformed", f"field {name!r} is {value!r}, expected a number")
        _finite(name, float(value))
        body[name] = float(value)
    for name in _FLAGS[kind]:
        value = obj.get(name)
        if not isinstance(value, bool):
            raise Rejected("malformed", f"field {name!r} is {value!r}, expected true/false")
        body[name] = value
    if kind == "obs" and "target" in obj:
        body["target"] = _target(obj["target"])
    return Message(
        kind,
        team,
        int(obj["src"]),
        int(obj["boot"]),
        int(obj["seq"]),
        float(obj["stamp"]),
        int(obj["tick"]),
        float(obj["t"]),
        body,
    )


def _target(value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise Rejected("malformed", "field 'target' is not an object")
    out: dict[str, Any] = {}
    for name in ("r", "v"):
        vec = value.get(name)
        if not isinstance(vec, list) or not all(_is_num(x) for x in vec):
            raise Rejected("malformed", f"field 'target.{name}' is not a list of numbers")
        if len(vec) != 2:
            raise Rejected("size", f"field 'target.{name}' has {len(vec)} entries, expected 2")
        for x in vec:
            _finite(f"target.{name}", float(x))
        out[name] = [float(x) for x in vec]
    for name in ("theta", "omega"):
        x = value.get(name)
        if not _is_num(x):
            raise Rejected("malformed", f"field 'target.{name}' is {x!r}, expected a number")
        _finite(f"target.{name}", float(x))
        out[name] = float(x)
    return out


class SequenceGuard:
    """Per-(sender, key) replay and reordering check.

    A message is fresh when its ``boot`` is newer than the newest boot seen
    from that sender on that key, or equal with a larger ``seq``. A smaller
    boot is a replay of an earlier incarnation; an equal ``(boot, seq)`` is a
    replay (or a duplicate); a smaller ``seq`` is out of order.
    """

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, int]] = {}

    def check(self, key_expr: str, msg: Message) -> bool:
        """Accept ``msg`` (record it and return True) or raise :class:`Rejected`."""
        last = self._last.get(key_expr)
        if last is not None:
            boot, seq = last
            if msg.boot < boot:
                raise Rejected("replayed", f"boot {msg.boot} older than {boot} on {key_expr}")
            if msg.boot == boot:
                if msg.seq == seq:
                    raise Rejected("replayed", f"seq {msg.seq} seen before on {key_expr}")
                if msg.seq < seq:
                    raise Rejected("out_of_order", f"seq {msg.seq} after {seq} on {key_expr}")
        self._last[key_expr] = (msg.boot, msg.seq)
        return True
