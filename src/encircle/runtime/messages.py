"""The runtime's wire format: typed message schemas, their validation, signatures, freshness.

Every message is one UTF-8 JSON object (schema version :data:`SCHEMA_VERSION`)
whose fields are those of one of the pydantic models of :data:`SCHEMAS`: the
common header :class:`Header` and a body per ``type``. The models are the one
definition of the format: :func:`decode` validates with them (types, vector
sizes, finiteness, no unknown field) and :func:`ros2_msg` writes the ROS 2
interface files ``docs/ros2/*.msg`` from them.

On a secured team (``--keys``) the JSON is followed by a newline, the signer's
identity and a signature (:mod:`encircle.runtime.keys`); the JSON itself is
unchanged. Anything refused gets a reason from :data:`REJECT_REASONS`; it is
counted, logged and never acted on.
"""

from __future__ import annotations

import hashlib
import json
import re
import time
import typing
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

__all__ = [
    "AHEAD_TICKS",
    "BOOT_SKEW",
    "IDENTITY_REASONS",
    "MAX_MEMBERS",
    "MAX_NEARBY",
    "MAX_PAYLOAD",
    "MAX_RATE",
    "REJECT_REASONS",
    "ROS2_NAMES",
    "SCHEMAS",
    "SCHEMA_VERSION",
    "SECURITY_REASONS",
    "SEQ_WINDOW",
    "Change",
    "Members",
    "Message",
    "Nearby",
    "Proximity",
    "Rejected",
    "SequenceGuard",
    "decode",
    "encode",
    "excerpt",
    "key",
    "ros2_msg",
]

SCHEMA_VERSION = 1

#: Why a message can be refused (the keys of every node's rejection counter).
REJECT_REASONS = (
    "oversize",  # larger than the message type's MAX_PAYLOAD, refused before decoding
    "rate",  # beyond the per-key rate limit (MAX_RATE), dropped before decoding
    "malformed",  # not JSON, not an object, a missing, unknown or mistyped field
    "version",  # schema version other than SCHEMA_VERSION
    "size",  # a vector of the wrong length
    "nonfinite",  # NaN or infinity in a number
    "team",  # another team's prefix or team field
    "sender",  # src does not match the key expression
    "unsigned",  # a secured node got a message without a signature
    "unauthorized",  # signed by an identity that may not publish this message
    "signature",  # the signature does not verify against the claimed sender's certificate
    "future",  # a boot or a stamp later than the receiver's clock allows (BOOT_SKEW)
    "conflict",  # two incarnations (boots) speak for one identity at the same time
    "jump",  # a sequence number further ahead of the newest than SEQ_WINDOW allows
    "ahead",  # a tick far ahead of the receiver's, or after the run's last tick
    "bounds",  # a command outside the hard limits of the world
    "implausible",  # a neighbour's state or an observation that no honest run produces
    "replayed",  # sequence number already seen (duplicate or replay)
    "out_of_order",  # sequence number below the newest one seen, or a tick already closed
)

#: The refusals that only a faulty or hostile sender causes; network faults
#: (duplicates, reordering, late messages) cause the others.
SECURITY_REASONS = tuple(r for r in REJECT_REASONS if r not in ("replayed", "out_of_order"))

#: The refusals that say someone else speaks for the identity the message claims
#: (named in the run's health by that identity).
IDENTITY_REASONS = ("future", "conflict", "jump")

#: A boot or a stamp may be at most this far ahead of the receiver's wall clock, ns:
#: a restart is recognised by its later boot, and an absurd boot cannot make every
#: later message of the real sender look like a replay.
BOOT_SKEW = 5_000_000_000

#: A tick more than this far ahead of the receiver's is refused.
AHEAD_TICKS = 16

#: Most messages per second a receiver takes on one key expression (a token bucket
#: of this rate and a burst of MAX_RATE // 10 in front of the decoder), and the rate
#: at which a sender's sequence numbers may run ahead (:class:`SequenceGuard`).
#: Every key carries at most one message per tick and sender.
MAX_RATE = 2000

#: A sequence number may run this far ahead of the newest one seen on its key, plus
#: MAX_RATE per second since that one arrived (lost messages leave gaps; a sender
#: cannot have sent faster than the rate limit lets through).
SEQ_WINDOW = 64

#: Largest payload of each message type, bytes, refused before decoding. A state,
#: a command, a hello or a clock message is under 1 kB (signature included); an
#: observation carries at most MAX_NEARBY vehicles and MAX_MEMBERS changes.
MAX_PAYLOAD = {"hello": 4096, "state": 4096, "cmd": 4096, "clock": 4096, "obs": 2**20}

#: Characters of a refused input kept in its record (with a digest of the whole).
EXCERPT = 48

TYPES = ("hello", "obs", "state", "cmd", "clock")
WORLD_TYPES = ("obs", "clock")
_TEAM = re.compile(r"^[A-Za-z0-9_-]{1,64}$")

# --------------------------------------------------------------------- schemas
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


def _leaders(description: str) -> Any:
    """A field only leaders send (followers leave it out: ``None``)."""
    return Field(None, description="leaders: " + description)


class Header(BaseModel):
    """The common header of every message."""

    model_config = _STRICT

    schema_version: Literal[1] = Field(alias="schema", description="schema version, 1")
    team: str = Field(description="must equal the team segment of the key expression")
    src: int = Field(ge=0, lt=2**31, description="vehicle 1..N; 0 = the world / camera")
    boot: int = Field(ge=0, lt=2**63, description="sender incarnation, ns since epoch at start")
    seq: int = Field(ge=0, lt=2**63, description="strictly increasing per sender and key")
    stamp: float = Field(description="sender wall-clock time, s since epoch")
    tick: int = Field(ge=-1, lt=2**63, description="controller tick k (-1 for hello)")
    t: float = Field(description="virtual time t_k, s")


class Target(BaseModel):
    """What a leader's camera reports of the target besides its position."""

    model_config = _STRICT

    r: Vec2 = Field(description="target position (used only by an ideal sensor), m")
    v: Vec2 = Field(description="measured target velocity (Assumption 3), m/s")
    theta: float = Field(description="target heading, rad")
    omega: float = Field(description="target turn rate, rad/s")


#: Most vehicles a proximity report lists (more than a safe team packs into any
#: sensing disc the scenario limits allow; bounds the message).
MAX_NEARBY = 4096


class Nearby(BaseModel):
    """A vehicle the camera sees within the receiver's sensing radius."""

    model_config = _STRICT

    vehicle: int = Field(ge=1, lt=2**31, description="1-based vehicle number")
    pose: Vec3 = Field(description="[x, y, theta] of that vehicle, m, m, rad")
    velocity: Vec2 = Field(description="velocity of its virtual point, m/s")


class Proximity(BaseModel):
    """The proximity sensor of the safety filter: what every vehicle senses, every tick."""

    model_config = _STRICT

    target_r: Vec2 = Field(description="true target position, m")
    target_v: Vec2 = Field(description="true target velocity, m/s")
    vehicles: tuple[Nearby, ...] = Field(
        max_length=MAX_NEARBY,
        description="the vehicles whose virtual points are within the sensing radius, by number",
    )


#: Most vehicles or membership changes a membership report lists (bounds the message).
MAX_MEMBERS = 4096


class Change(BaseModel):
    """A loss or a join that has taken effect, as the camera saw it."""

    model_config = _STRICT

    time: float = Field(description="when it happened (the event's time), s")
    vehicle: int = Field(ge=1, lt=2**31, description="1-based vehicle number")
    lose: bool = Field(description="true: the vehicle is lost; false: it joined")


class Members(BaseModel):
    """Who is on the field (a changing team): what an agent learns its membership from."""

    model_config = _STRICT

    joining: tuple[int, ...] = Field(
        max_length=MAX_MEMBERS, description="the vehicles not on the field at t = 0, by number"
    )
    changes: tuple[Change, ...] = Field(
        max_length=MAX_MEMBERS,
        description="every loss and join that has taken effect so far, in time order",
    )


class Hello(Header):
    """Agent i -> world and out-neighbours, during startup."""

    type: Literal["hello"]
    ready: bool = Field(description="the agent hears all its in-neighbours")


class Observation(Header):
    """World/camera -> agent i, every tick."""

    type: Literal["obs"]
    pose: Vec3 = Field(description="[x, y, theta] of vehicle i, m, m, rad")
    meas: Vec2 | None = _leaders("held noisy target measurement (32), m")
    target: Target | None = _leaders("the target as measured")
    xc: Vec2 | None = _leaders("the filter state last commanded, m")
    proximity: Proximity | None = Field(None, description="safety filter on: the proximity sensor")
    members: Members | None = Field(None, description="a changing team: who is on the field")


class State(Header):
    """Agent i -> its out-neighbours, every tick."""

    type: Literal["state"]
    r_vv: Vec2 = Field(description="virtual-vehicle position (6), m")
    R: Vec2 = Field(description="enclosing position R_i (16), m")
    u: Vec2 = Field(description="input of the previous tick u_i^{k-1}, m/s")
    xc: Vec2 | None = _leaders("consensus-filter state (34), m")
    meas: Vec2 | None = _leaders("the measurement this tick, m")


class Command(Header):
    """Agent i -> world / robot base, every tick."""

    type: Literal["cmd"]
    v: float = Field(description="linear speed command (10), m/s")
    omega: float = Field(description="angular speed command (10), rad/s")
    u: Vec2 = Field(description="virtual-vehicle input u_i^k, m/s")
    R: Vec2 = Field(description="enclosing position R_i, m")
    xc: Vec2 | None = _leaders("filter state, m")
    meas: Vec2 | None = Field(
        None,
        description="leaders: the measurement used (held while the view of the target is "
        "down), m: what the world records",
    )


class Clock(Header):
    """World -> everyone, every tick; ``done`` ends the run."""

    type: Literal["clock"]
    done: bool = Field(description="the run is over")


#: Every message model, by ``type``.
SCHEMAS: dict[str, type[Header]] = {
    "hello": Hello,
    "obs": Observation,
    "state": State,
    "cmd": Command,
    "clock": Clock,
}
_ANY = TypeAdapter[Any](
    Annotated[Hello | Observation | State | Command | Clock, Field(discriminator="type")]
)
_HEADER_FIELDS = frozenset(Header.model_fields) | {"type"}


def valid_team(team: str) -> bool:
    """Whether ``team`` may be a key-expression segment (letters, digits, ``-``, ``_``)."""
    return bool(_TEAM.match(team))


def key(team: str, kind: str, src: int | str) -> str:
    """The key expression ``encircle/<team>/<kind>/<src>``."""
    return f"encircle/{team}/{kind}/{src}"


def excerpt(data: bytes | str) -> str:
    """What a refusal record keeps of an input: a short prefix and a digest, never the input.

    ``repr`` of at most :data:`EXCERPT` characters, then the length and the first 16
    hex digits of the input's SHA-256 (enough to match a record to a capture).
    """
    raw = data if isinstance(data, bytes) else data.encode(errors="replace")
    head = raw[:EXCERPT].decode(errors="replace")
    if len(raw) <= EXCERPT:
        return repr(head)
    return f"{head!r}... ({len(raw)} bytes, sha256 {hashlib.sha256(raw).hexdigest()[:16]})"


class Rejected(ValueError):
    """A message refused by :func:`decode`, a signature check or a :class:`SequenceGuard`."""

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


def _reason(exc: ValidationError) -> Rejected:
    """The reason of the first validation error (a model error names the field)."""
    err = exc.errors(include_url=False)[0]
    loc = excerpt(".".join(str(p) for p in err["loc"][1:]) or "message")
    kind = err["type"]
    if err["loc"][1:2] == ("schema",):
        version = excerpt(repr(err.get("input")))
        return Rejected("version", f"schema version {version}, expected {SCHEMA_VERSION}")
    if kind == "finite_number":
        return Rejected("nonfinite", f"field {loc} is not finite")
    if kind in ("too_long", "too_short") or (kind == "missing" and isinstance(err["loc"][-1], int)):
        return Rejected("size", f"field {loc} has the wrong number of entries")
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        kind = excerpt(repr(err.get("input")))
        return Rejected("malformed", f"type {kind}, expected one of {TYPES}")
    if kind == "json_invalid":
        return Rejected("malformed", "not JSON")
    return Rejected("malformed", f"field {loc}: {excerpt(err['msg'])}")


def decode(payload: bytes, key_expr: str, team: str) -> Message:
    """Parse and validate one message received on ``key_expr``.

    Checks, in order: the key expression is ``encircle/<team>/...``; the
    payload is the JSON of one of :data:`SCHEMAS` (types, sizes, finiteness, a
    known schema version); its team,
    type and sender agree with the key expression.

    Raises
    ------
    Rejected
        With the reason (one of :data:`REJECT_REASONS`).
    """
    parts = key_expr.split("/")
    if len(parts) != 4 or parts[0] != "encircle":
        raise Rejected("team", f"key {excerpt(key_expr)} is not under encircle/{team}/")
    if parts[1] != team:
        raise Rejected("team", f"key {excerpt(key_expr)} is not team {team!r}'s")
    limit = MAX_PAYLOAD.get(parts[2], min(MAX_PAYLOAD.values()))
    if len(payload) > limit:
        raise Rejected("oversize", f"{len(payload)} bytes on {key_expr}, at most {limit}")
    try:
        model: Any = _ANY.validate_json(payload)
    except ValidationError as exc:
        raise _reason(exc) from None
    kind = model.type
    if model.team != team:
        raise Rejected("team", f"team field {excerpt(model.team)}, expected {team!r}")
    if parts[2] != kind:
        raise Rejected("malformed", f"a {kind!r} message on key {key_expr!r}")
    if kind in WORLD_TYPES:
        # The world (src 0) addresses these; the key's last segment is the receiver.
        if model.src != 0:
            raise Rejected("sender", f"a {kind!r} message from src {model.src}, expected 0")
    elif parts[3] != str(model.src):
        raise Rejected("sender", f"src {model.src} on key {key_expr!r}")
    body = {
        name: value
        for name, value in model.model_dump(mode="json", exclude_none=True).items()
        if name not in _HEADER_FIELDS and name != "schema_version"
    }
    return Message(
        kind,
        team,
        model.src,
        model.boot,
        model.seq,
        model.stamp,
        model.tick,
        model.t,
        body,
    )


@dataclass
class _Incarnation:
    """What a receiver knows of one boot of one sender: its newest ``seq`` per key and
    the receiver's clock (monotonic, s) when that one arrived."""

    boot: int
    seq: dict[str, tuple[int, float]] = field(default_factory=dict)


class SequenceGuard:
    """Freshness and identity rules, per sender (``src``) and key expression.

    Within one boot, ``seq`` increases strictly on each key: an equal one is a replay
    (or a duplicate), a smaller one out of order. It may run ahead of the newest one
    seen by at most :data:`SEQ_WINDOW` plus :data:`MAX_RATE` per second since that one
    arrived, and the first one of a key by as much since the boot began (``jump``).

    A later boot is a restart of a vehicle: it takes over, and the boot before it is
    over. If the boot before speaks again (a sequence number it had not used), two
    sources speak for one identity (``conflict``). The world (``src`` 0) does not
    restart within a run: any second boot of it is a conflict. A boot or a stamp more
    than :data:`BOOT_SKEW` ahead of the receiver's wall clock is refused (``future``).

    :meth:`check` records nothing; :meth:`record` makes an accepted message the
    newest, so that a message can be authenticated between the two and a forgery
    never moves the window.
    """

    def __init__(
        self,
        wall_ns: typing.Callable[[], int] = time.time_ns,
        clock: typing.Callable[[], float] = time.monotonic,
    ) -> None:
        self._current: dict[int, _Incarnation] = {}
        self._past: dict[int, dict[int, _Incarnation]] = {}
        self._wall_ns = wall_ns
        self._clock = clock

    def stale(self, key_expr: str, msg: Message) -> Rejected | None:
        """A replay or a reordering of the current boot (cheap: refused before any
        signature check), else ``None``."""
        cur = self._current.get(msg.src)
        if cur is None or msg.boot > cur.boot:
            return None
        if msg.boot < cur.boot:
            old = self._past.get(msg.src, {}).get(msg.boot)
            last = None if old is None else old.seq.get(key_expr)
            if last is None or msg.seq <= last[0]:
                # A boot that is over: only a new word of it (a conflict) needs its signature.
                return Rejected("replayed", f"boot {msg.boot} older than {cur.boot} on {key_expr}")
            return None
        if key_expr not in cur.seq:
            return None
        seq = cur.seq[key_expr][0]
        if msg.seq == seq:
            return Rejected("replayed", f"seq {msg.seq} seen before on {key_expr}")
        if msg.seq < seq:
            return Rejected("out_of_order", f"seq {msg.seq} after {seq} on {key_expr}")
        return None

    def check(self, key_expr: str, msg: Message) -> None:
        """Raise :class:`Rejected` unless ``msg`` is fresh; record nothing."""
        wall = self._wall_ns()
        limit = wall + BOOT_SKEW
        if msg.stamp * 1e9 > limit:
            raise Rejected("future", f"stamp {msg.stamp} is after {limit / 1e9} on {key_expr}")
        cur = self._current.get(msg.src)
        if cur is None or msg.boot > cur.boot:
            if msg.boot > limit:
                raise Rejected("future", f"boot {msg.boot} is after {limit} on {key_expr}")
            if cur is not None and msg.src == 0:
                raise Rejected("conflict", f"a second world, boot {msg.boot} after {cur.boot}")
            # A first contact: at most the window plus the rate since the sender's boot
            # (its clock may be BOOT_SKEW ahead of ours).
            self._jump(key_expr, msg.seq, 0, (limit - msg.boot) / 1e9)
            return
        if msg.boot < cur.boot:
            old = self._past.get(msg.src, {}).get(msg.boot)
            last = None if old is None else old.seq.get(key_expr)
            if last is not None and msg.seq > last[0]:
                raise Rejected(
                    "conflict",
                    f"boot {msg.boot} speaks (seq {msg.seq}) after boot {cur.boot} on {key_expr}",
                )
            raise Rejected("replayed", f"boot {msg.boot} older than {cur.boot} on {key_expr}")
        stale = self.stale(key_expr, msg)
        if stale is not None:
            raise stale
        got = cur.seq.get(key_expr)
        if got is None:
            self._jump(key_expr, msg.seq, 0, (limit - msg.boot) / 1e9)
        else:
            self._jump(key_expr, msg.seq, got[0], self._clock() - got[1])

    @staticmethod
    def _jump(key_expr: str, seq: int, last: int, elapsed: float) -> None:
        allowed = SEQ_WINDOW + MAX_RATE * max(elapsed, 0.0)
        if seq - last > allowed:
            raise Rejected("jump", f"seq {seq} after {last} on {key_expr}, at most {allowed:.0f}")

    def record(self, key_expr: str, msg: Message) -> None:
        """Make ``msg`` (checked and authenticated) the newest of its key."""
        cur = self._current.get(msg.src)
        if cur is None or msg.boot > cur.boot:
            if cur is not None:
                past = self._past.setdefault(msg.src, {})
                past[cur.boot] = cur
                if len(past) > 8:  # a vehicle restarted many times: keep its latest boots
                    del past[min(past)]
            cur = self._current[msg.src] = _Incarnation(msg.boot)
        cur.seq[key_expr] = (msg.seq, self._clock())

    def accept(self, key_expr: str, msg: Message) -> bool:
        """:meth:`check` and :meth:`record` (an unsigned node); True or :class:`Rejected`."""
        self.check(key_expr, msg)
        self.record(key_expr, msg)
        return True


# ----------------------------------------------------------- ROS 2 interfaces
#: ROS 2 interface name of each model (``docs/ros2/<name>.msg``).
ROS2_NAMES: dict[type[BaseModel], str] = {
    Header: "Header",
    Target: "Target",
    Nearby: "Nearby",
    Proximity: "Proximity",
    Change: "Change",
    Members: "Members",
    Hello: "Hello",
    Observation: "Observation",
    State: "State",
    Command: "Command",
    Clock: "Clock",
}
_ROS2_SCALARS = {float: "float64", int: "int64", bool: "bool", str: "string"}


def _ros2_type(annotation: Any) -> tuple[str, bool]:
    """The ROS 2 type of a field and whether it is optional (a bounded sequence)."""
    args = typing.get_args(annotation)
    if type(None) in args:
        inner = next(a for a in args if a is not type(None))
        base, _ = _ros2_type(inner)
        return base, True
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return f"encircle_msgs/{ROS2_NAMES[annotation]}", False
    if typing.get_origin(annotation) is tuple and args[-1] is Ellipsis:
        # A variable-length sequence (its bound is the field's max_length).
        base, _ = _ros2_type(args[0])
        return f"{base}[]", False
    if typing.get_origin(annotation) is tuple:
        return f"{_ROS2_SCALARS[args[0]]}[{len(args)}]", False
    if typing.get_origin(annotation) is Literal:
        return _ROS2_SCALARS[type(args[0])], False
    return _ROS2_SCALARS[annotation], False


def ros2_msg(model: type[BaseModel]) -> str:
    """The ROS 2 ``.msg`` text of a schema model (``docs/ros2/<name>.msg``).

    Message models start with the header; an optional field becomes a
    sequence of at most one element (``[<=1]``) or, for a vector, a bounded
    array (``[<=N]``) that is empty when the field is absent.
    """
    name = ROS2_NAMES[model]
    doc = (model.__doc__ or "").strip().splitlines()[0]
    lines = [f"# encircle_msgs/{name}: {doc}"]
    own = model.model_fields
    if model is not Header and issubclass(model, Header):
        kind = typing.get_args(own["type"].annotation)[0]
        lines[0] += f' (type "{kind}")'
        lines.append("encircle_msgs/Header header")
        own = {k: v for k, v in own.items() if k not in Header.model_fields and k != "type"}
    if model is Header:
        lines.append(f"uint8 SCHEMA_VERSION={SCHEMA_VERSION}")
    for fname, info in own.items():
        ros, optional = _ros2_type(info.annotation)
        bound = next((m.max_length for m in info.metadata if hasattr(m, "max_length")), None)
        if ros.endswith("[]") and bound is not None:
            ros = f"{ros[:-2]}[<={bound}]"
        # ROS 2 field names are lower case; the bridge maps ``R`` to ``r``.
        wire = (info.alias or fname).lower()
        if optional:
            ros = ros.replace("[", "[<=") if "[" in ros else f"{ros}[<=1]"
        lines.append(f"{ros} {wire}  # {info.description}")
    return "\n".join(lines) + "\n"
