"""Process entry points (one agent, the world) and the launcher of a whole team.

:func:`run_agent` and :func:`run_world` are what ``encircle agent`` and
``encircle world`` call: they open a Zenoh session, drive the node with the
wall clock and write a JSON summary. :func:`launch` starts the world and N
agents as separate processes (``python -m encircle.cli ...``) in one process
group, optionally kills and restarts agents on a schedule, and writes the same
outputs as ``encircle run`` plus the run's health.

No child outlives the launcher: on SIGINT or SIGTERM it stops the world
(which saves what it recorded, so a partial result is still written) and
then the whole group; if the launcher itself is killed, each child gets
SIGTERM from the kernel (``PR_SET_PDEATHSIG`` on Linux) or notices that its
parent is gone (a parent-pid check in its loop) and exits. Agents also exit
as soon as the world's liveliness token disappears.
"""

from __future__ import annotations

import contextlib
import ctypes
import faulthandler
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from ..io import save_result
from ..logs import LOG_FILES, LogKind, open_log
from ..plan import check_sampled_stability, make_plan
from ..results import Result
from ..scenario import Scenario, load_scenario
from .agent import Agent, AgentRow, check_resilient, check_supported
from .clock import NodeIO, run_node, write_json
from .config import DEFAULT_ENDPOINT, DEFAULT_TLS_ENDPOINT, RuntimeConfig, is_loopback
from .keys import WORLD, Keyring, identity, split_signed, vehicle_of
from .messages import IDENTITY_REASONS, SECURITY_REASONS, Rejected, decode, key
from .transport import FaultyTransport, Security, Transport, ZenohTransport, acl_rules, fault_rng
from .world import World, load_log

__all__ = [
    "EXIT_UNHEALTHY",
    "Health",
    "Interrupted",
    "Kill",
    "LaunchReport",
    "launch",
    "read_scenario",
    "recover",
    "run_agent",
    "run_world",
]

#: Agents listen on an ephemeral loopback port unless told otherwise.
AGENT_LISTEN = "tcp/127.0.0.1:0"

#: Exit status of ``encircle launch`` when the run finished but is unhealthy
#: (messages refused for security reasons, commands clipped, deadlines missed
#: beyond the threshold, a process that died unexpectedly); 2 stays for bad input.
EXIT_UNHEALTHY = 4

#: The launcher's pid, in the environment of its children (they exit when it is gone).
PARENT_ENV = "ENCIRCLE_LAUNCHER_PID"
_PR_SET_PDEATHSIG = 1


def read_scenario(source: str | Path | Scenario | Mapping[str, Any]) -> Scenario:
    """Load a scenario (as :func:`encircle.load_scenario`) or the ``.json`` a launcher
    hands its children."""
    if isinstance(source, str | Path) and Path(source).suffix == ".json":
        path = Path(source)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ScenarioError("scenario", f"cannot read {str(source)!r}: {exc}") from None
        return load_scenario(data)
    return load_scenario(source)


def _publishers(team: str, name: str) -> list[str]:
    """The key expressions identity ``name`` may publish on (its liveliness token included)."""
    if name == WORLD:
        kinds = ("obs", "clock")
        return [key(team, k, "*") for k in kinds] + [key(team, "alive", 0)]
    i = vehicle_of(name)
    return [key(team, k, i) for k in ("hello", "state", "cmd", "alive")] if i else []


def keyring(config: RuntimeConfig, src: int) -> Keyring | None:
    """Process ``src``'s keys on a secured team (``None`` without ``--keys``)."""
    return None if config.keys is None else Keyring(config.keys, identity(src))


def _transport(
    config: RuntimeConfig, src: int, fault_seed: int, keys: Keyring | None, listen: Sequence[str]
) -> Transport:
    security = None
    if keys is not None:
        acl = acl_rules(config.team, {n: _publishers(config.team, n) for n in keys.identities})
        security = Security(str(keys.tls.ca), str(keys.tls.key), str(keys.tls.cert), acl)
    net: Transport = ZenohTransport(
        listen, config.connect, security, config.zenoh_config, insecure=config.insecure
    )
    if config.faults.active:
        net = FaultyTransport(net, config.faults, fault_rng(fault_seed, src), time.monotonic)
    return net


def insecure_warning(config: RuntimeConfig) -> str | None:
    """The warning to print when ``--insecure`` exposes an unauthenticated team."""
    exposed = []
    if config.keys is None:
        exposed = [ep for ep in (*config.listen, *config.connect) if not is_loopback(ep)]
    if config.insecure and config.zenoh_config is not None:
        from .transport import file_exposure

        exposed += file_exposure(
            config.zenoh_config, config.listen, config.connect, secured=config.keys is not None
        )
    if not exposed:
        return None
    return (
        f"WARNING: --insecure: anyone who can reach {', '.join(exposed)} can join team "
        f"{config.team!r} and forge any message (see `encircle keys`)"
    )


def _bind_to_parent() -> int | None:
    """Die with the launcher: ask the kernel for SIGTERM when our parent exits.

    Returns the launcher's pid (for the loop's own check), or ``None`` when
    this process was not started by a launcher.
    """
    text = os.environ.get(PARENT_ENV)
    if not text or not text.isdigit():
        return None
    parent = int(text)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent:
        # The launcher died before the request was in place.
        raise SystemExit(128 + int(signal.SIGTERM))
    return parent


#: Seconds a process may take to close its session once its run is over.
CLOSE_GRACE = 3.0


def _close(net: Transport) -> None:
    """Close the session, but never hang in it: after :data:`CLOSE_GRACE` s the
    process dumps its threads' stacks to its log and exits (status 1)."""
    faulthandler.dump_traceback_later(CLOSE_GRACE, exit=True)
    net.close()
    faulthandler.cancel_dump_traceback_later()


def _terminate_on_signal() -> None:
    def handler(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, handler)


def _fault_seed(sc: Scenario, config: RuntimeConfig) -> int:
    if config.faults.seed is not None:
        return config.faults.seed
    return sc.seed if config.seed is None else config.seed


def run_agent(
    scenario: Scenario, vehicle: int, config: RuntimeConfig, summary: str | Path | None = None
) -> dict[str, Any]:
    """Run one vehicle's agent in this process until the world ends the run.

    Returns the agent's summary (also written to ``summary`` as JSON).
    """
    check_supported(scenario)
    AgentRow.from_scenario(scenario, vehicle)  # validate before opening a session
    _terminate_on_signal()
    parent = _bind_to_parent()
    keys = keyring(config, vehicle)
    listen = config.listen
    net = _transport(config, vehicle, _fault_seed(scenario, config), keys, listen)
    agent: Agent | None = None
    try:
        agent = Agent(scenario, vehicle, config, NodeIO(net, time.time_ns(), keyring=keys))
        run_node(agent, net, parent=parent)
        if not agent.started and any(e["event"] == "world_silent" for e in agent.events):
            raise ScenarioError(
                "--connect",
                f"heard no world on {', '.join(config.connect)} within "
                f"{config.startup_timeout:g} s",
            )
        return agent.summary()
    finally:
        if agent is not None and summary is not None:
            write_json(str(summary), agent.summary())
        _close(net)


def agent_session(
    scenario: Scenario, vehicle: int, config: RuntimeConfig
) -> tuple[Transport, Keyring | None]:
    """Vehicle ``vehicle``'s session on its team and, on a secured team, its keys (the
    session :func:`run_agent` opens; close it with :func:`close_session`)."""
    keys = keyring(config, vehicle)
    return _transport(config, vehicle, _fault_seed(scenario, config), keys, config.listen), keys


def close_session(net: Transport) -> None:
    """Close a session opened by :func:`agent_session`, never hanging in it."""
    _close(net)


def world_time_limit(scenario: Scenario, config: RuntimeConfig) -> float:
    """Wall-clock bound on a world's run, s: startup plus the worst case of every tick."""
    ticks = math.ceil(scenario.duration / scenario.sample_period) + 1
    per_tick = config.deadline if config.clock == "lockstep" else scenario.sample_period
    return config.startup_timeout + ticks * per_tick * 1.5 + 10.0


def run_world(
    scenario: Scenario,
    config: RuntimeConfig,
    log: str | Path | None = None,
    summary: str | Path | None = None,
    live: Mapping[LogKind, str | Path] | None = None,
) -> World:
    """Run the world in this process; write its log (``.npz``) and summary (JSON).

    ``live`` maps a kind of robotics log (``"rerun"``, ``"mcap"``) to the file
    the world writes it to as it records (:mod:`encircle.logs`).
    """
    check_supported(scenario)
    _terminate_on_signal()
    parent = _bind_to_parent()
    keys = keyring(config, 0)
    world = World(scenario, config, NodeIO(_NullTransport(), time.time_ns(), keyring=keys))
    try:
        for kind, path in (live or {}).items():
            world.logs.append(open_log(kind, path, scenario, world.n_steps + 1))
    except OSError as exc:
        raise ScenarioError(f"--{kind}", f"cannot write {str(path)!r} ({exc.strerror})") from None
    net = _transport(config, 0, _fault_seed(scenario, config), keys, config.listen)
    world.net = net
    try:
        tick = None
        if log is not None:
            tick = _checkpoints(world, str(log))
        run_node(world, net, limit=world_time_limit(scenario, config), parent=parent, tick=tick)
        return world
    finally:
        # Whatever ended the loop (the run's end, SIGTERM, the launcher's death),
        # what was recorded is saved.
        try:
            if log is not None:
                world.save_log(str(log))
            if summary is not None:
                write_json(str(summary), world.summary())
        except OSError as exc:
            raise ScenarioError("--log", f"cannot write the world's record: {exc}") from None
        finally:
            for live_log in world.logs:
                live_log.close()
            _close(net)


#: Wall seconds between the world's saves of its record while it runs, so that
#: even a world killed without warning (SIGKILL) leaves most of its run.
CHECKPOINT_PERIOD = 1.0


def _checkpoints(world: World, path: str) -> Any:
    """A loop hook that saves the world's record every :data:`CHECKPOINT_PERIOD` s."""
    state = {"next": time.monotonic() + CHECKPOINT_PERIOD, "filled": 0}

    def tick(now: float) -> None:
        if now >= state["next"] and world.filled > state["filled"]:
            world.save_log(path)
            state["filled"] = world.filled
            state["next"] = now + CHECKPOINT_PERIOD

    return tick


class _NullTransport:
    """Placeholder until the world's real transport is open (validation first)."""

    def publish(self, key_expr: str, payload: bytes) -> None:
        raise RuntimeError("no transport")

    def subscribe(self, key_expr: str) -> None:
        raise RuntimeError("no transport")

    def receive(self, timeout: float) -> None:
        return None

    def flush(self, now: float) -> float:
        return math.inf

    def announce(self, key_expr: str) -> None:
        raise RuntimeError("no transport")

    def watch(self, key_expr: str) -> None:
        raise RuntimeError("no transport")

    def close(self) -> None:
        return None


# ----------------------------------------------------------------- launcher
@dataclass(frozen=True)
class Kill:
    """Kill agent ``vehicle`` (SIGKILL) when the world reaches ``at`` s of run
    time; restart it at ``restart`` s (``None``: never)."""

    vehicle: int
    at: float
    restart: float | None = None

    @classmethod
    def parse(cls, text: str) -> Kill:
        """``"I@T"`` or ``"I@T:T2"`` (vehicle I killed at T s, restarted at T2 s)."""
        expected = (
            "expected VEHICLE@TIME or VEHICLE@TIME:RESTART with a vehicle number >= 1 "
            "and finite times 0 <= TIME < RESTART (s)"
        )
        try:
            who, when = text.split("@")
            at, _, again = when.partition(":")
            kill = cls(int(who), float(at), float(again) if again else None)
        except ValueError:
            raise ScenarioError("--kill", f"got {text!r}, {expected}") from None
        times = (kill.at,) if kill.restart is None else (kill.at, kill.restart)
        if (
            kill.vehicle < 1
            or not all(math.isfinite(t) and t >= 0 for t in times)
            or (kill.restart is not None and kill.restart <= kill.at)
        ):
            raise ScenarioError("--kill", f"got {text!r}, {expected}")
        return kill


@dataclass(frozen=True)
class Health:
    """What went wrong in a launched run, beyond the scenario's own metrics.

    Attributes
    ----------
    problems : tuple of str
        One line per kind of problem; empty for a healthy run.
    security : dict of str to int
        Messages refused for security reasons (:data:`SECURITY_REASONS`),
        summed over every node and incarnation.
    clipped : int
        Commands the world clipped to its limits.
    missed : dict of str to int
        Missed deadlines per vehicle (those killed on purpose excluded from the check).
    died : dict of str to int or None
        Processes that ended with an unexpected exit status.
    interrupted : int or None
        The signal that stopped the launcher (SIGINT, SIGTERM), if any.
    """

    problems: tuple[str, ...] = ()
    security: dict[str, int] = field(default_factory=dict)
    clipped: int = 0
    missed: dict[str, int] = field(default_factory=dict)
    died: dict[str, int | None] = field(default_factory=dict)
    interrupted: int | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "problems": list(self.problems),
            "security_refusals": self.security,
            "commands_clipped": self.clipped,
            "missed_deadlines": self.missed,
            "unexpected_exits": self.died,
            "interrupted": self.interrupted,
        }


@dataclass
class LaunchReport:
    """What :func:`launch` produced.

    Attributes
    ----------
    result : Result
        Built from the world's log (partial, ``complete`` false, when the run
        was interrupted or the world stopped early).
    world : dict
        The world's summary (missed deadlines, latencies, rejections, events).
    agents : dict of int to list of dict
        Each vehicle's summaries, one per incarnation (restarts append).
    returncodes : dict of str to int or None
    out : Path
    health : Health
    """

    result: Result
    world: dict[str, Any]
    agents: dict[int, list[dict[str, Any]]]
    returncodes: dict[str, int | None] = field(default_factory=dict)
    out: Path = Path()
    health: Health = field(default_factory=Health)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Interrupted(Exception):
    """The launcher was stopped by a signal before the world recorded anything."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"interrupted by signal {signum} before the run began; nothing recorded")


class _Stopped(Exception):
    """SIGTERM (or SIGINT) reached the launcher."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"signal {signum}")


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[None]:
    """Turn SIGINT and SIGTERM into :class:`_Stopped` while the team runs.

    Signal handlers can only be set from the main thread; elsewhere (a
    launcher run from a test's thread) the caller's handling stays.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise _Stopped(signum)

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


class _Team:
    """The launcher's children: one process group, started and stopped together."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.pgid: int | None = None

    def start(self, tag: str, args: list[str]) -> subprocess.Popen[bytes]:
        env = dict(os.environ)
        src = str(Path(__file__).resolve().parents[2])
        # Children must import this very copy of encircle (e.g. a source checkout).
        env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env[PARENT_ENV] = str(os.getpid())
        with open(self.logs / f"{tag}.log", "ab") as fh:
            try:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "encircle.cli", *args],
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    env=env,
                    process_group=self.pgid or 0,
                )
            except PermissionError:
                # The group is gone (all its members exited): start a new one.
                proc = subprocess.Popen(
                    [sys.executable, "-m", "encircle.cli", *args],
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    env=env,
                    process_group=0,
                )
                self.pgid = proc.pid
        if self.pgid is None:
            self.pgid = proc.pid
        self.procs[tag] = proc
        return proc

    def error_line(self, tag: str) -> str:
        """The last ``error:`` line a child printed (or its exit status)."""
        try:
            lines = (self.logs / f"{tag}.log").read_text(errors="replace").splitlines()
        except OSError:
            lines = []
        for line in reversed(lines):
            if "error:" in line:
                return line.split("error:", 1)[1].strip()
        return f"exited with status {self.procs[tag].returncode}; see {self.logs / (tag + '.log')}"

    def stop(self, grace: float) -> None:
        """SIGTERM the world first (it saves its record), then everyone; SIGKILL what is left."""
        order = sorted(self.procs.items(), key=lambda kv: kv[0] != "world")
        for tag, proc in order:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.terminate()
            if tag == "world":
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=grace)
        end = time.monotonic() + grace
        for proc in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.05, end - time.monotonic()))
        if self.pgid is not None:
            # Anything of the group still there (e.g. a child that ignored SIGTERM).
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.pgid, signal.SIGKILL)
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=5.0)


def _wait_listening(endpoint: str, proc: subprocess.Popen[bytes], timeout: float) -> None:
    """Wait until a ``tcp/`` or ``tls/`` ``HOST:PORT`` endpoint accepts connections (agents
    then connect at once instead of through Zenoh's retry back-off)."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.split("#")[0].rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)


def _reachable(endpoint: str) -> str:
    """The endpoint a process on this host connects to for a listening endpoint."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.split("#")[0].rpartition(":")
    if not port.isdigit() or int(port) == 0:
        raise ScenarioError(
            "--listen",
            f"got {endpoint!r}, expected a fixed port (the agents must know where to connect)",
        )
    wild = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}
    return f"{proto}/{wild.get(host, host)}:{port}"


def team_endpoints(cfg: RuntimeConfig) -> RuntimeConfig:
    """The world's ``listen`` and the agents' ``connect`` of a launched team, made to match.

    Neither given: a free loopback port. Only ``--listen``: the agents connect
    to it (a wildcard address through loopback). Only ``--connect``: the world
    listens there. Both: every ``--connect`` must be one of the ``--listen``
    endpoints as reached from this host.

    Raises
    ------
    ScenarioError
        When they cannot match.
    """
    defaults = ((DEFAULT_ENDPOINT,), (DEFAULT_TLS_ENDPOINT,))
    listen_default, connect_default = cfg.listen in defaults, cfg.connect in defaults
    if listen_default and connect_default:
        proto = "tls" if cfg.keys is not None else "tcp"
        ep = f"{proto}/127.0.0.1:{free_port()}"
        return replace(cfg, listen=(ep,), connect=(ep,))
    if connect_default:
        return replace(cfg, connect=tuple(_reachable(ep) for ep in cfg.listen))
    if listen_default:
        return replace(cfg, listen=cfg.connect)
    reachable = {_reachable(ep) for ep in cfg.listen} | set(cfg.listen)
    for ep in cfg.connect:
        if ep not in reachable:
            raise ScenarioError(
                "--connect",
                f"got {ep!r}, expected one of the world's --listen endpoints "
                f"({', '.join(sorted(reachable))})",
            )
    return cfg


def _prepare_out(out: Path) -> Path:
    logs = out / "logs"
    try:
        logs.mkdir(parents=True, exist_ok=True)
        probe = logs / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ScenarioError(
            "--out", f"cannot write to {str(out)!r} ({exc.strerror}), expected a directory"
        ) from None
    return logs


def launch(
    scenario: str | Path | Scenario | dict[str, Any],
    out: str | Path,
    config: RuntimeConfig | None = None,
    *,
    kills: Sequence[Kill] = (),
    live: Sequence[LogKind] = (),
) -> LaunchReport:
    """Start the world and one agent process per vehicle, run, stop, and save.

    Parameters
    ----------
    scenario : path, preset name, Scenario or mapping
    out : path
        Output directory: the ``encircle run`` outputs (:func:`encircle.save_result`) plus
        ``runtime.json`` (every node's counters and the run's health) and
        ``logs/`` (one log per process).
    config : RuntimeConfig, optional
        Endpoints as :func:`team_endpoints` makes them match.
    kills : sequence of Kill
        Fault schedule: agents to kill and restart at given run times.
    live : sequence of {"rerun", "mcap"}
        Robotics logs the world writes live, as it records, to ``logs/run.rrd``
        and ``logs/run.mcap`` (open them while the run goes on); moved to
        ``run.rrd`` and ``run.mcap`` beside the result at the end.

    Returns
    -------
    LaunchReport
        Also after SIGINT or SIGTERM (then ``health.interrupted`` is the
        signal and the result is partial).

    Raises
    ------
    ScenarioError
        Bad input, or a child that could not bind, connect or read its keys
        (its one-line error).
    Interrupted
        SIGINT or SIGTERM before the world recorded anything.
    """
    sc = read_scenario(scenario)
    check_supported(sc)
    if not sc.allow_unstable:
        check_sampled_stability(make_plan(sc))
    cfg = team_endpoints(config or RuntimeConfig())
    check_resilient(sc, cfg.resilient)
    if cfg.zenoh_config is not None and not cfg.insecure:
        from .transport import file_exposure, refuse_exposure

        for listen in (cfg.listen, (cfg.agent_listen,)):  # the world's, the agents'
            refuse_exposure(
                file_exposure(cfg.zenoh_config, listen, cfg.connect, secured=cfg.keys is not None)
            )
    n = sc.vehicles.count
    for k in kills:
        if not 1 <= k.vehicle <= n:
            raise ScenarioError("--kill", f"got vehicle {k.vehicle}, expected 1..{n}")
    if cfg.keys is not None:
        # Every process's keys, checked before anything starts.
        for src in range(n + 1):
            keyring(cfg, src)
    out = Path(out)
    logs_wanted = tuple(live)
    logs = _prepare_out(out)
    scen_path = logs / "scenario.json"
    scen_path.write_text(json.dumps(sc.to_dict(), indent=1), encoding="utf-8")
    # What `encircle recover` needs if the launcher dies before saving the result.
    write_json(str(logs / "launch.json"), {"config": cfg.as_dict()})
    agent_cfg = replace(cfg, listen=(cfg.agent_listen,))

    team = _Team(logs)
    incarnations = {i: 0 for i in range(1, n + 1)}
    killed: set[str] = set()
    interrupted: int | None = None

    def tag_of(i: int, inc: int) -> str:
        return f"agent-{i}" + (f".{inc}" if inc else "")

    def start_agent(i: int) -> None:
        tag = tag_of(i, incarnations[i])
        args = ["agent", str(scen_path), "--vehicle", str(i), *agent_cfg.to_args()]
        args += ["--summary", str(logs / f"{tag}.json")]
        team.start(tag, args)

    monitor: Transport | None = None
    try:
        with _stop_on_signals():
            try:
                wargs = ["world", str(scen_path), *cfg.to_args()]
                wargs += ["--log", str(logs / "world.npz"), "--summary", str(logs / "world.json")]
                for kind in logs_wanted:
                    wargs += [f"--{kind}", str(logs / LOG_FILES[kind])]
                world = team.start("world", wargs)
                _wait_listening(cfg.connect[0], world, timeout=20.0)
                if world.poll() is not None:
                    raise ScenarioError("world", team.error_line("world"))
                for i in range(1, n + 1):
                    start_agent(i)
                if kills:
                    monitor = _transport(
                        replace(cfg, faults=replace(cfg.faults, loss=0, duplicate=0, delay=0)),
                        0,
                        0,
                        keyring(cfg, 0),
                        (cfg.agent_listen,),
                    )
                    monitor.subscribe(key(cfg.team, "clock", 0))
                _supervise(sc, cfg, team, monitor, kills, incarnations, killed, start_agent)
            except _Stopped as stop:
                interrupted = stop.signum
            except KeyboardInterrupt:
                interrupted = int(signal.SIGINT)
            finally:
                if monitor is not None:
                    monitor.close()
                team.stop(grace=3.0)
    except (_Stopped, KeyboardInterrupt) as stop:
        # A second signal while stopping: the group is stopped all the same.
        interrupted = getattr(stop, "signum", int(signal.SIGINT))
        team.stop(grace=0.5)
    codes = {tag: proc.returncode for tag, proc in team.procs.items()}

    if not (logs / "world.npz").exists():
        if interrupted is not None:
            raise Interrupted(interrupted)
        raise ScenarioError(
            "world",
            f"the world ended (exit status {codes.get('world')}) before recording anything; "
            f"see {logs}",
        )
    result = load_log(sc, str(logs / "world.npz"))
    world_summary = _read_json(logs / "world.json")
    agents: dict[int, list[dict[str, Any]]] = {}
    for i in range(1, n + 1):
        agents[i] = [
            _read_json(logs / f"{tag_of(i, inc)}.json") for inc in range(incarnations[i] + 1)
        ]
    health = _health(
        world_summary, agents, codes, killed, {k.vehicle for k in kills}, cfg, result.time.size
    )
    if interrupted is not None:
        health = replace(
            health,
            interrupted=interrupted,
            problems=(
                f"interrupted by signal {interrupted}: the result is partial",
                *health.problems,
            ),
        )
    try:
        write_json(
            str(out / "runtime.json"),
            {
                "config": cfg.as_dict(),
                "returncodes": codes,
                "health": health.as_dict(),
                "world": world_summary,
                "agents": agents,
            },
        )
        save_result(result, out, overwrite=True)
        for kind in logs_wanted:
            if (logs / LOG_FILES[kind]).exists():
                (logs / LOG_FILES[kind]).replace(out / LOG_FILES[kind])
    except OSError as exc:
        raise ScenarioError("--out", f"cannot write the results to {str(out)!r}: {exc}") from None
    return LaunchReport(result, world_summary, agents, codes, out, health)


def _supervise(
    sc: Scenario,
    cfg: RuntimeConfig,
    team: _Team,
    monitor: Transport | None,
    kills: Sequence[Kill],
    incarnations: dict[int, int],
    killed: set[str],
    start_agent: Any,
) -> None:
    """Watch the team until the world ends: carry out the kill schedule, catch a child
    that fails to start (its one-line error, as ScenarioError)."""
    pending = sorted(kills, key=lambda k: k.at)
    restarts: list[Kill] = []
    limit = time.monotonic() + world_time_limit(sc, cfg) + 10.0
    world = team.procs["world"]
    while world.poll() is None:
        if time.monotonic() > limit:
            break  # the world has its own limit; this is the backstop
        for tag, proc in team.procs.items():
            if tag != "world" and tag not in killed and proc.poll() == 2:
                raise ScenarioError(tag, team.error_line(tag))
        if monitor is None:
            time.sleep(0.05)
            continue
        got = monitor.receive(0.05)
        if got is None:
            continue
        try:
            msg = decode(split_signed(got[1]), got[0], cfg.team)
        except Rejected:
            continue
        while pending and msg.t >= pending[0].at:
            k = pending.pop(0)
            tag = f"agent-{k.vehicle}" + (
                f".{incarnations[k.vehicle]}" if incarnations[k.vehicle] else ""
            )
            killed.add(tag)
            team.procs[tag].kill()
            team.procs[tag].wait(timeout=5.0)
            if k.restart is not None:
                restarts.append(k)
                restarts.sort(key=lambda x: x.restart or 0.0)
        while restarts and msg.t >= (restarts[0].restart or 0.0):
            k = restarts.pop(0)
            incarnations[k.vehicle] += 1
            start_agent(k.vehicle)
    # Agents leave within a second of the world's "done" or of its disappearance.
    end = time.monotonic() + 5.0
    for proc in team.procs.values():
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=max(0.05, end - time.monotonic()))


def _health(
    world: dict[str, Any],
    agents: dict[int, list[dict[str, Any]]],
    codes: dict[str, int | None],
    killed: set[str],
    killed_vehicles: set[int],
    cfg: RuntimeConfig,
    recorded: int,
) -> Health:
    """The run's health from the nodes' summaries and exit statuses; ``recorded``: the
    steps of the record that was saved (what the result holds)."""
    security = dict.fromkeys(SECURITY_REASONS, 0)
    for summary in [world, *(s for inc in agents.values() for s in inc)]:
        for reason, count in summary.get("rejected", {}).items():
            if reason in security:
                security[reason] += int(count)
    problems: list[str] = []
    refused = sum(security.values())
    if refused:
        detail = ", ".join(f"{r} {c}" for r, c in security.items() if c)
        problems.append(f"security: {refused} messages refused ({detail})")
    problems += _identity_lines(world, agents)
    clipped = sum(int(c) for c in world.get("commands_clipped", {}).values())
    if clipped:
        problems.append(f"commands: the world clipped {clipped} commands to its limits")
    ticks = max(int(world.get("ticks", 0) or 0), 1)
    missed = {str(k): int(v) for k, v in world.get("missed_deadlines", {}).items()}
    late = {
        v: c
        for v, c in missed.items()
        if int(v) not in killed_vehicles and c > cfg.max_missed * ticks
    }
    if late:
        detail = ", ".join(f"vehicle {v} {c}" for v, c in late.items())
        problems.append(
            f"deadlines: missed beyond {cfg.max_missed:.0%} of {ticks} ticks ({detail})"
        )
    died = {tag: code for tag, code in codes.items() if tag not in killed and code != 0}
    if died:
        detail = ", ".join(f"{tag} exit {code}" for tag, code in died.items())
        problems.append(f"processes: unexpected exit ({detail})")
    if not world.get("complete", False):
        why = "" if "missing" not in world else "; the world left no summary"
        problems.append(f"world: the run is incomplete ({recorded} steps recorded{why})")
    return Health(tuple(problems), security, clipped, missed, died)


def _identity_lines(world: dict[str, Any], agents: dict[int, list[dict[str, Any]]]) -> list[str]:
    """One line per identity that another source spoke for (a second boot, a sequence
    jump, a boot or stamp in the future), with the nodes that saw it."""
    seen: dict[str, Counter[str]] = {}
    where: dict[str, set[str]] = {}
    nodes = [("world", world)] + [(f"agent {i}", s) for i, incs in agents.items() for s in incs]
    isolated: dict[str, set[str]] = {}
    for name, summary in nodes:
        for who, counts in summary.get("refused_from", {}).items():
            seen.setdefault(who, Counter()).update({r: int(c) for r, c in counts.items()})
            where.setdefault(who, set()).add(name)
        for j in summary.get("isolated", {}):
            isolated.setdefault(identity(int(j)), set()).add(name)
    lines = []
    for who in sorted(seen):
        detail = ", ".join(
            f"{r} {c}" for r, c in sorted(seen[who].items()) if c and r in IDENTITY_REASONS
        )
        if detail:
            lines.append(
                f"identity: {who} was spoken for by another source ({detail}; seen by "
                f"{', '.join(sorted(where[who]))})"
            )
        count = seen[who].get("implausible", 0)
        if count:
            by = isolated.get(who)
            lines.append(
                f"implausible: {who} sent {count} messages no honest run produces"
                + (f"; isolated by {', '.join(sorted(by))}" if by else "")
            )
    return lines


def recover(out: str | Path) -> LaunchReport:
    """Build a launched run's outputs from what its processes saved, after the launcher
    died before saving them (SIGKILL): ``result.nc`` and the rest from the world's
    record (``logs/world.npz``, its last checkpoint if the world was killed too), and
    ``runtime.json`` from the nodes' summaries. The health says it was recovered.

    Raises
    ------
    ScenarioError
        When ``out`` holds no launched run's record.
    """
    out = Path(out)
    logs = out / "logs"
    if not (logs / "world.npz").exists() or not (logs / "scenario.json").exists():
        raise ScenarioError(
            "DIR", f"no launched run's record in {str(out)!r} (expected logs/world.npz)"
        )
    sc = read_scenario(logs / "scenario.json")
    saved = _read_json(logs / "launch.json").get("config")
    cfg = RuntimeConfig.from_dict(saved) if isinstance(saved, dict) else RuntimeConfig()
    result = load_log(sc, str(logs / "world.npz"))
    if result.time.size == 0:  # killed after the record's first save, before its first step
        raise ScenarioError(
            "DIR", f"no launched run's steps in {str(out)!r} (logs/world.npz holds none yet)"
        )
    world = _read_json(logs / "world.json")
    agents: dict[int, list[dict[str, Any]]] = {}
    for i in range(1, sc.vehicles.count + 1):
        tags = sorted(
            (p.stem for p in logs.glob(f"agent-{i}*.json")),
            key=lambda t: int(t.partition(".")[2] or 0),
        )
        agents[i] = [
            _read_json(logs / f"{t}.json") for t in tags if t.split(".")[0] == f"agent-{i}"
        ]
    health = _health(world, agents, {}, set(), set(), cfg, result.time.size)
    health = replace(
        health,
        problems=(
            "launcher: it ended without saving the run; recovered from the saved record",
            *health.problems,
        ),
    )
    try:
        write_json(
            str(out / "runtime.json"),
            {"config": cfg.as_dict(), "returncodes": {}, "health": health.as_dict(),
             "world": world, "agents": agents, "recovered": True},
        )  # fmt: skip
        save_result(result, out, overwrite=True)
    except OSError as exc:
        raise ScenarioError("DIR", f"cannot write the results to {str(out)!r}: {exc}") from None
    return LaunchReport(result, world, agents, {}, out, health)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        return data
    except (OSError, ValueError):
        return {"missing": str(path.name)}
