"""Settings of a runtime deployment (middleware, clock, deadlines, staleness, faults).

These are not part of the scenario (which describes the mathematics of a run):
they describe how one run is deployed on processes and a network. The CLI
builds them from options; :func:`RuntimeConfig.to_args` turns them back into
the options a launcher passes to its children.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Literal

from ..errors import ScenarioError
from .messages import valid_team

__all__ = ["DEFAULT_ENDPOINT", "Faults", "RuntimeConfig"]

#: The world listens here by default and agents connect to it (loopback only).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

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
    stale_ticks : int
        A neighbour (agent) or a vehicle's command (world) older than this
        many ticks is dropped (agent: removed from the sums, world: vehicle stopped).
    startup_timeout : float
        Seconds the world waits for all agents to report ready.
    idle_timeout : float
        Seconds without a message from the world after which an agent exits.
    seed : int or None
        Root seed of the world's draws (initial poses, noise); ``None``: the scenario's.
    faults : Faults
    """

    team: str = "default"
    clock: Clock = "lockstep"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    deadline: float = 1.0
    wait: float | None = None
    stale_ticks: int = 3
    startup_timeout: float = 30.0
    idle_timeout: float = 10.0
    seed: int | None = None
    faults: Faults = field(default_factory=Faults)

    def __post_init__(self) -> None:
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
        if not (isinstance(self.stale_ticks, int) and self.stale_ticks >= 1):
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

    def neighbour_wait(self, sample_period: float) -> float:
        """The agents' wait for in-neighbour states, wall-clock s."""
        if self.wait is not None:
            return self.wait
        return 0.5 * (self.deadline if self.clock == "lockstep" else sample_period)

    def to_args(self) -> list[str]:
        """CLI options that rebuild this configuration in a child process."""
        f = self.faults
        args = ["--team", self.team, "--clock", self.clock]
        for ep in self.listen:
            args += ["--listen", ep]
        for ep in self.connect:
            args += ["--connect", ep]
        args += ["--deadline", repr(self.deadline), "--stale-ticks", str(self.stale_ticks)]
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
        return args

    def as_dict(self) -> dict[str, object]:
        return asdict(self)
