"""Process entry points (one agent, the world) and the launcher of a whole team.

:func:`run_agent` and :func:`run_world` are what ``encircle agent`` and
``encircle world`` call: they open a Zenoh session, drive the node with the
wall clock and write a JSON summary. :func:`launch` starts the world and N
agents as separate processes (``python -m encircle.cli ...``), optionally
kills and restarts agents on a schedule, always stops every child it started
(terminate, then kill), and writes the same outputs as ``encircle run``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from ..io import save_result
from ..plan import check_sampled_stability, make_plan
from ..results import Result
from ..scenario import Scenario, load_scenario
from .agent import Agent, AgentRow, check_supported
from .clock import run_node, write_json
from .config import DEFAULT_ENDPOINT, RuntimeConfig
from .messages import Rejected, decode, key
from .transport import FaultyTransport, Transport, ZenohTransport, fault_rng
from .world import World, load_log

__all__ = ["Kill", "LaunchReport", "launch", "read_scenario", "run_agent", "run_world"]

#: Agents listen on an ephemeral loopback port unless told otherwise.
AGENT_LISTEN = "tcp/127.0.0.1:0"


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


def _transport(config: RuntimeConfig, src: int, fault_seed: int) -> Transport:
    net: Transport = ZenohTransport(config.listen, config.connect)
    if config.faults.active:
        net = FaultyTransport(net, config.faults, fault_rng(fault_seed, src), time.monotonic)
    return net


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
    net = _transport(config, vehicle, _fault_seed(scenario, config))
    agent: Agent | None = None
    try:
        agent = Agent(scenario, vehicle, config, net, time.time_ns())
        run_node(agent, net)
        return agent.summary()
    finally:
        if agent is not None and summary is not None:
            write_json(str(summary), agent.summary())
        net.close()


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
) -> World:
    """Run the world in this process; write its log (``.npz``) and summary (JSON)."""
    check_supported(scenario)
    _terminate_on_signal()
    world = World(scenario, config, _NullTransport(), time.time_ns())
    net = _transport(config, 0, _fault_seed(scenario, config))
    world.net = net
    try:
        run_node(world, net, limit=world_time_limit(scenario, config))
        return world
    finally:
        if log is not None:
            world.save_log(str(log))
        if summary is not None:
            write_json(str(summary), world.summary())
        net.close()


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
        try:
            who, when = text.split("@")
            at, _, again = when.partition(":")
            return cls(int(who), float(at), float(again) if again else None)
        except ValueError:
            raise ScenarioError(
                "--kill", f"got {text!r}, expected VEHICLE@TIME or VEHICLE@TIME:RESTART"
            ) from None


@dataclass
class LaunchReport:
    """What :func:`launch` produced.

    Attributes
    ----------
    result : Result
        Built from the world's log.
    world : dict
        The world's summary (missed deadlines, latencies, rejections, events).
    agents : dict of int to list of dict
        Each vehicle's summaries, one per incarnation (restarts append).
    returncodes : dict of str to int or None
    out : Path
    """

    result: Result
    world: dict[str, Any]
    agents: dict[int, list[dict[str, Any]]]
    returncodes: dict[str, int | None] = field(default_factory=dict)
    out: Path = Path()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _child(args: list[str], log_path: Path) -> subprocess.Popen[bytes]:
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[2])
    # Children must import this very copy of encircle (e.g. a source checkout).
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    with open(log_path, "ab") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-m", "encircle.cli", *args],
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=env,
        )
    return proc


def _wait_listening(endpoint: str, proc: subprocess.Popen[bytes], timeout: float) -> None:
    """Wait until a ``tcp/HOST:PORT`` endpoint accepts connections (agents then connect
    at once instead of through Zenoh's retry back-off)."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        return
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)


def _stop(proc: subprocess.Popen[bytes], grace: float) -> None:
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5.0)


def launch(
    scenario: str | Path | Scenario | dict[str, Any],
    out: str | Path,
    config: RuntimeConfig | None = None,
    *,
    kills: Sequence[Kill] = (),
) -> LaunchReport:
    """Start the world and one agent process per vehicle, run, stop, and save.

    Parameters
    ----------
    scenario : path, preset name, Scenario or mapping
    out : path
        Output directory: the ``encircle run`` outputs (:func:`encircle.save_result`) plus
        ``runtime.json`` (every node's counters) and ``logs/`` (one log per process).
    config : RuntimeConfig, optional
        With the default endpoint, a free loopback port is chosen.
    kills : sequence of Kill
        Fault schedule: agents to kill and restart at given run times.

    Returns
    -------
    LaunchReport
    """
    sc = read_scenario(scenario)
    check_supported(sc)
    if not sc.allow_unstable:
        check_sampled_stability(make_plan(sc))
    cfg = config or RuntimeConfig()
    n = sc.vehicles.count
    for k in kills:
        if not 1 <= k.vehicle <= n:
            raise ScenarioError("--kill", f"got vehicle {k.vehicle}, expected 1..{n}")
    if cfg.listen == (DEFAULT_ENDPOINT,) and cfg.connect == (DEFAULT_ENDPOINT,):
        ep = f"tcp/127.0.0.1:{free_port()}"
        cfg = replace(cfg, listen=(ep,), connect=(ep,))
    out = Path(out)
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    scen_path = logs / "scenario.json"
    scen_path.write_text(json.dumps(sc.to_dict(), indent=1), encoding="utf-8")
    world_cfg = cfg
    agent_cfg = replace(cfg, listen=(AGENT_LISTEN,))

    procs: dict[str, subprocess.Popen[bytes]] = {}
    codes: dict[str, int | None] = {}
    incarnations = {i: 0 for i in range(1, n + 1)}

    def start_agent(i: int) -> None:
        tag = f"agent-{i}" + (f".{incarnations[i]}" if incarnations[i] else "")
        args = ["agent", str(scen_path), "--vehicle", str(i), *agent_cfg.to_args()]
        args += ["--summary", str(logs / f"{tag}.json")]
        procs[tag] = _child(args, logs / f"{tag}.log")

    monitor: ZenohTransport | None = None
    try:
        wargs = ["world", str(scen_path), *world_cfg.to_args()]
        wargs += ["--log", str(logs / "world.npz"), "--summary", str(logs / "world.json")]
        procs["world"] = _child(wargs, logs / "world.log")
        _wait_listening(cfg.connect[0], procs["world"], timeout=20.0)
        for i in range(1, n + 1):
            start_agent(i)
        if kills:
            monitor = ZenohTransport((AGENT_LISTEN,), cfg.connect)
            monitor.subscribe(key(cfg.team, "clock", 0))
        pending = sorted(kills, key=lambda k: k.at)
        restarts: list[Kill] = []
        limit = time.monotonic() + world_time_limit(sc, cfg) + 10.0
        world = procs["world"]
        while world.poll() is None:
            if time.monotonic() > limit:
                raise TimeoutError("the world did not finish in time")
            if monitor is None:
                time.sleep(0.05)
                continue
            got = monitor.receive(0.05)
            if got is None:
                continue
            try:
                msg = decode(got[1], got[0], cfg.team)
            except Rejected:
                continue
            while pending and msg.t >= pending[0].at:
                k = pending.pop(0)
                tag = f"agent-{k.vehicle}" + (
                    f".{incarnations[k.vehicle]}" if incarnations[k.vehicle] else ""
                )
                procs[tag].kill()
                procs[tag].wait(timeout=5.0)
                if k.restart is not None:
                    restarts.append(k)
                    restarts.sort(key=lambda x: x.restart or 0.0)
            while restarts and msg.t >= (restarts[0].restart or 0.0):
                k = restarts.pop(0)
                incarnations[k.vehicle] += 1
                start_agent(k.vehicle)
        deadline = time.monotonic() + 10.0
        for proc in procs.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    finally:
        if monitor is not None:
            monitor.close()
        for proc in procs.values():
            _stop(proc, grace=3.0)
        codes = {tag: proc.returncode for tag, proc in procs.items()}

    if not (logs / "world.npz").exists():
        raise ScenarioError(
            "world", f"the world wrote no log (exit code {codes.get('world')}); see {logs}"
        )
    result = load_log(sc, str(logs / "world.npz"))
    world_summary = _read_json(logs / "world.json")
    agents: dict[int, list[dict[str, Any]]] = {}
    for i in range(1, n + 1):
        agents[i] = []
        for inc in range(incarnations[i] + 1):
            tag = f"agent-{i}" + (f".{inc}" if inc else "")
            agents[i].append(_read_json(logs / f"{tag}.json"))
    write_json(
        str(out / "runtime.json"),
        {"config": cfg.as_dict(), "returncodes": codes, "world": world_summary, "agents": agents},
    )
    save_result(result, out)
    return LaunchReport(result, world_summary, agents, codes, out)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        return data
    except (OSError, ValueError):
        return {"missing": str(path.name)}
