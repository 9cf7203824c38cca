"""Settings of a runtime deployment (middleware, clock, deadlines, staleness, faults).

These are not part of the scenario (which describes the mathematics of a run):
they describe how one run is deployed on processes and a network. The CLI
builds them from options; :func:`RuntimeConfig.to_args` turns them back into
the options a launcher passes to its children.
"""

from __future__ import annotations

import ipaddress
import math
from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING, Any, Literal

from ..errors import ScenarioError
from .messages import valid_team

if TYPE_CHECKING:
    from ..scenario import Scenario

__all__ = ["DEFAULT_ENDPOINT", "DEFAULT_TLS_ENDPOINT", "Faults", "RuntimeConfig", "is_loopback"]

#: The world listens here by default and agents connect to it (loopback only).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: The same with keys (``--keys``): mutual TLS on loopback.
DEFAULT_TLS_ENDPOINT = "tls/127.0.0.1:7447"
#: Link protocols that ``--keys`` secures (both use Zenoh's TLS settings).
SECURE_PROTOCOLS = ("tls", "quic")


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint ``proto/host:port[#...]`` names a loopback address."""
    addr = endpoint.partition("/")[2].split("#")[0]
    host = addr.rpartition(":")[0] if ":" in addr else addr
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _make_keys_hint(keys: str) -> str:
    return (
        f"make keys with `encircle keys init {keys}`, `encircle keys issue {keys} --world` "
        f"and `encircle keys issue {keys} --vehicle I` (one per vehicle), then pass "
        f"--keys {keys}; or pass --insecure to allow unauthenticated peers"
    )


Clock = Literal["lockstep", "realtime"]


def _probability(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
        raise ScenarioError(f"runtime.{name}", f"got {value!r}, expected a probability in [0, 1]")


@dataclass(frozen=True)
class Faults:
    """Injected network faults, applied by each sender to its data messages.

    Parameters
    ----------
    loss : float
        Probability that a published ``obs``, ``state`` or ``cmd`` message is dropped.
    duplicate : float
        Probability that it is sent twice.
    delay : float
        Probability that it is held back for ``delay_time`` before sending.
    delay_time : float
        Hold time of a delayed message, s of wall-clock time.
    seed : int or None
        Root seed of the fault draws; sender ``src`` uses
        ``SeedSequence(seed, spawn_key=(FAULT_STREAM, src))``. ``None``: the run seed.
    """

    loss: float = 0.0
    duplicate: float = 0.0
    delay: float = 0.0
    delay_time: float = 0.05
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "delay"):
            _probability(name, getattr(self, name))
        if not (math.isfinite(self.delay_time) and self.delay_time >= 0):
            raise ScenarioError(
                "runtime.delay_time", f"got {self.delay_time!r}, expected a time >= 0 s"
            )

    @property
    def active(self) -> bool:
        return self.loss > 0 or self.duplicate > 0 or self.delay > 0


@dataclass(frozen=True)
class RuntimeConfig:
    """How a run is deployed.

    Parameters
    ----------
    team : str
        Key-expression prefix segment, ``encircle/<team>/...``.
    clock : {"lockstep", "realtime"}
        Virtual time advanced by the world when every command of a tick has
        arrived (or ``deadline`` passed), or wall-clock ticks.
    listen, connect : tuple of str
        Zenoh endpoints: the world listens on ``listen``; agents listen on an
        ephemeral loopback port and connect to ``connect``.
    deadline : float
        Lock-step: wall-clock seconds the world waits for a tick's commands.
    wait : float or None
        Wall-clock seconds an agent waits for its in-neighbours' states of a
        tick before computing with the last values; default half of
        ``deadline`` (lock-step) or of the sample period (real time).
    stale_ticks : int or None
        A neighbour (agent) or a vehicle's command (world) older than this
        many ticks is dropped (agent: removed from the sums, world: vehicle stopped);
        ``None``: the scenario's ``graph.stale_ticks`` (:meth:`stale`).
    startup_timeout : float
        Seconds the world waits for all agents to report ready.
    idle_timeout : float
        Seconds without a message from the world after which an agent exits.
    seed : int or None
        Root seed of the world's draws (initial poses, noise); ``None``: the scenario's.
    faults : Faults
    keys : str or None
        Directory of the team's keys (``encircle keys``): mutual TLS on every
        link and a signature on every message. With the default endpoints,
        ``tls/`` on loopback.
    zenoh_config : str or None
        A Zenoh configuration file (JSON5) the settings above are laid over.
    insecure : bool
        Allow endpoints off loopback without keys (anyone who can reach
        them can join the team and forge any message).
    max_missed : float
        Fraction of ticks a vehicle may miss its deadline before the run is
        reported unhealthy.
    max_speed, max_turn_rate : float
        Hard limits of the world on commands, m/s and rad/s, on top of the
        vehicles' own (a command beyond them is clipped and counted).
    resilient : int
        F of the resilient law (W-MSR): each agent drops, per coordinate, the F
        largest and the F smallest neighbour terms beyond its own before the
        consensus sum; the vehicle graph must be (2F + 1)-robust. 0: off.
    """

    team: str = "default"
    clock: Clock = "lockstep"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    deadline: float = 1.0
    wait: float | None = None
    stale_ticks: int | None = None
    startup_timeout: float = 30.0
    idle_timeout: float = 10.0
    seed: int | None = None
    faults: Faults = field(default_factory=Faults)
    keys: str | None = None
    zenoh_config: str | None = None
    insecure: bool = False
    max_missed: float = 0.05
    max_speed: float = 100.0
    max_turn_rate: float = 100.0
    resilient: int = 0

    def __post_init__(self) -> None:
        if self.keys is not None:
            # With keys, the default loopback endpoints become their TLS twins.
            for name in ("listen", "connect"):
                if getattr(self, name) == (DEFAULT_ENDPOINT,):
                    object.__setattr__(self, name, (DEFAULT_TLS_ENDPOINT,))
        self._check()

    def _check(self) -> None:
        if not valid_team(self.team):
            raise ScenarioError(
                "runtime.team",
                f"got {self.team!r}, expected 1-64 letters, digits, '-' or '_'",
            )
        if self.clock not in ("lockstep", "realtime"):
            raise ScenarioError(
                "runtime.clock", f"got {self.clock!r}, expected 'lockstep' or 'realtime'"
            )
        for name in ("deadline", "startup_timeout", "idle_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ScenarioError(f"runtime.{name}", f"got {value!r}, expected a time > 0 s")
        if self.wait is not None and not (math.isfinite(self.wait) and self.wait >= 0):
            raise ScenarioError("runtime.wait", f"got {self.wait!r}, expected a time >= 0 s")
        if self.stale_ticks is not None and not (
            isinstance(self.stale_ticks, int) and self.stale_ticks >= 1
        ):
            raise ScenarioError(
                "runtime.stale_ticks", f"got {self.stale_ticks!r}, expected a whole number >= 1"
            )
        for name in ("listen", "connect"):
            for ep in getattr(self, name):
                if "/" not in ep:
                    raise ScenarioError(
                        f"runtime.{name}",
                        f"got {ep!r}, expected a Zenoh endpoint like {DEFAULT_ENDPOINT!r}",
                    )
                proto = ep.partition("/")[0]
                if self.keys is not None and proto not in SECURE_PROTOCOLS:
                    raise ScenarioError(
                        f"--{name}",
                        f"got {ep!r} with --keys, expected a tls/ or quic/ endpoint "
                        "(keys secure those links only)",
                    )
                if self.keys is None and not self.insecure and not is_loopback(ep):
                    raise ScenarioError(
                        f"--{name}",
                        f"refusing {ep!r} off loopback without keys: " + _make_keys_hint("DIR"),
                    )
        if not (math.isfinite(self.max_missed) and 0.0 <= self.max_missed <= 1.0):
            raise ScenarioError(
                "runtime.max_missed", f"got {self.max_missed!r}, expected a fraction in [0, 1]"
            )
        if not (isinstance(self.resilient, int) and self.resilient >= 0):
            raise ScenarioError(
                "--resilient", f"got {self.resilient!r}, expected a whole number F >= 0"
            )
        for name in ("max_speed", "max_turn_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ScenarioError(
                    f"runtime.{name}", f"got {value!r}, expected a finite limit > 0"
                )

    @property
    def agent_listen(self) -> str:
        """Where an agent listens: an ephemeral loopback port, TLS with keys."""
        return ("tls" if self.keys is not None else "tcp") + "/127.0.0.1:0"

    def neighbour_wait(self, sample_period: float) -> float:
        """The agents' wait for in-neighbour states, wall-clock s."""
        if self.wait is not None:
            return self.wait
        return 0.5 * (self.deadline if self.clock == "lockstep" else sample_period)

    def stale(self, scenario: Scenario) -> int:
        """The staleness in ticks: ``stale_ticks``, else the scenario's ``graph.stale_ticks``."""
        return self.stale_ticks if self.stale_ticks is not None else scenario.graph.stale_ticks

    def to_args(self) -> list[str]:
        """CLI options that rebuild this configuration in a child process."""
        f = self.faults
        args = ["--team", self.team, "--clock", self.clock]
        for ep in self.listen:
            args += ["--listen", ep]
        for ep in self.connect:
            args += ["--connect", ep]
        args += ["--deadline", repr(self.deadline)]
        if self.stale_ticks is not None:
            args += ["--stale-ticks", str(self.stale_ticks)]
        args += ["--startup-timeout", repr(self.startup_timeout)]
        args += ["--idle-timeout", repr(self.idle_timeout)]
        if self.wait is not None:
            args += ["--wait", repr(self.wait)]
        if self.seed is not None:
            args += ["--seed", str(self.seed)]
        args += ["--loss", repr(f.loss), "--duplicate", repr(f.duplicate)]
        args += ["--delay", repr(f.delay), "--delay-time", repr(f.delay_time)]
        if f.seed is not None:
            args += ["--fault-seed", str(f.seed)]
        if self.keys is not None:
            args += ["--keys", self.keys]
        if self.zenoh_config is not None:
            args += ["--zenoh-config", self.zenoh_config]
        if self.insecure:
            args += ["--insecure"]
        args += ["--max-missed", repr(self.max_missed), "--max-speed", repr(self.max_speed)]
        args += ["--max-turn-rate", repr(self.max_turn_rate)]
        if self.resilient:
            args += ["--resilient", str(self.resilient)]
        return args

    def as_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RuntimeConfig:
        """The configuration :meth:`as_dict` wrote (JSON: lists for tuples)."""
        given = {k: v for k, v in data.items() if k in {f.name for f in fields(cls)}}
        for name in ("listen", "connect"):
            if name in given:
                given[name] = tuple(given[name])
        if isinstance(given.get("faults"), dict):
            given["faults"] = Faults(**given["faults"])
        return cls(**given)
