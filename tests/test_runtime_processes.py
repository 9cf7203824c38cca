"""The runtime as processes over Zenoh on loopback: secured teams, hostile peers, signals.

Every test uses 127.0.0.1 only, bounded waits, and checks that no process of
the team is left behind.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cases import team_keys
from encircle import simulate
from encircle.io import load_result
from encircle.runtime import RuntimeConfig, launch
from encircle.runtime.keys import init_team, issue
from encircle.runtime.launch import EXIT_UNHEALTHY, free_port
from encircle.scenario import Scenario, load_preset
from encircle.scenario.paths import set_path
from test_runtime import CHANGING, EXPERIMENT, UNSUPPORTED, assert_same_run, needs_zenoh

pytestmark = [pytest.mark.slow, needs_zenoh]
SRC = str(Path(__file__).resolve().parents[1] / "src")


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return team_keys(tmp_path_factory.mktemp("teamkeys"), "sec", 4)


def _case(tmp_path: Path, sc: Scenario) -> Path:
    path = tmp_path / f"{sc.name}.json"
    path.write_text(json.dumps(sc.to_dict()), encoding="utf-8")
    return path


def _cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": SRC}
    return subprocess.run(
        [sys.executable, "-m", "encircle.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def _team_processes(marker: str) -> dict[int, tuple[int, str]]:
    """Live (non-zombie) processes whose command line names ``marker``: pid -> (pgid, state)."""
    found: dict[int, tuple[int, str]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        state, _, pgrp = stat.rpartition(")")[2].split()[:3]
        if marker in cmd and state != "Z":
            found[int(entry)] = (int(pgrp), state)
    return found


def _group_members(pgids: set[int]) -> list[int]:
    """Live processes in any of the process groups ``pgids``."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        state, _, pgrp = stat.rpartition(")")[2].split()[:3]
        if int(pgrp) in pgids and state != "Z":
            out.append(int(entry))
    return out


def _wait_gone(marker: str, pgids: set[int], timeout: float) -> float:
    """Seconds until no process of the team is left (fails after ``timeout``)."""
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        if not _team_processes(marker) and not _group_members(pgids):
            return time.monotonic() - start
        time.sleep(0.05)
    raise AssertionError(f"left behind: {_team_processes(marker)} {_group_members(pgids)}")


# ----------------------------------------------------------------- hostile peer
HOSTILE = textwrap.dedent(
    """
    import json, sys, time
    import zenoh
    from encircle.runtime.keys import Keyring
    from encircle.runtime.messages import Message, encode

    spec = json.loads(sys.argv[1])
    team, ep = spec["team"], spec["endpoint"]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(["tls/127.0.0.1:0"]))
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    tls = {"root_ca_certificate": spec["ca"], "enable_mtls": True}
    if spec.get("cert"):
        tls.update(connect_private_key=spec["key"], connect_certificate=spec["cert"],
                   listen_private_key=spec["key"], listen_certificate=spec["cert"])
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    received, published = [], 0
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(json.dumps({"opened": False, "received": 0, "published": 0, "error": str(exc)}))
        sys.exit(0)
    sub = session.declare_subscriber(f"encircle/{team}/**",
                                     lambda s: received.append((str(s.key_expr),
                                                                bytes(s.payload.to_bytes()))))
    ring = Keyring(spec["keys"], "vehicle-2") if spec.get("sign") else None
    end = time.monotonic() + spec["duration"]
    far = time.time_ns() + 3600 * 10**9
    state = {"r_vv": [50.0, 50.0], "R": [0.0, 0.0], "u": [9.0, 9.0]}
    cmd = {"v": 1e300, "omega": 1e300, "u": [0.0, 0.0], "R": [0.0, 0.0]}
    seq = 10**6
    while time.monotonic() < end:
        time.sleep(0.02)
        if ring is None:
            continue
        seq += 1
        k = lambda kind, who: f"encircle/{team}/{kind}/{who}"
        forged = [
            (k("state", 2), Message("state", team, 3, 1, seq, 0.0, 5, 0.5, state)),
            (k("state", 2), Message("state", team, 2, far, seq, 0.0, 5, 0.5, state)),
            (k("cmd", 2), Message("cmd", team, 2, far, seq, 0.0, 5, 0.5, cmd)),
            (k("state", 3), Message("state", team, 3, 1, seq, 0.0, 5, 0.5, state)),
            (k("cmd", 3), Message("cmd", team, 3, 1, seq, 0.0, 5, 0.5, cmd)),
            (k("obs", 1), Message("obs", team, 0, 1, seq, 0.0, 6, 0.6,
                                  {"pose": [9.0, 9.0, 0.0]})),
            (k("clock", 0), Message("clock", team, 0, 1, seq, 0.0, 5, 0.5, {"done": True})),
        ]
        for key_expr, msg in forged:
            session.put(key_expr, ring.seal(key_expr, encode(msg)))
            published += 1
        # Vehicle 3's signature on vehicle 2's key expression.
        payload = encode(Message("state", team, 2, 1, seq, 0.0, 5, 0.5, state))
        session.put(k("state", 2), payload + b"\\nvehicle-3 AAAA")
        published += 1
        # Replays of vehicle 2's real, signed states.
        for key_expr, real in [r for r in received if r[0] == k("state", 2)][-2:]:
            session.put(key_expr, real)
            published += 1
    sub.undeclare()
    session.close()
    print(json.dumps({"opened": True, "received": len(received), "published": published}))
    """
)


def _hostile(tmp_path: Path, spec: dict[str, Any]) -> subprocess.Popen[str]:
    script = tmp_path / "hostile.py"
    script.write_text(HOSTILE, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": SRC}
    return subprocess.Popen(
        [sys.executable, str(script), json.dumps(spec)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )


def _launch_in_thread(*args: Any, **kw: Any) -> tuple[threading.Thread, dict[str, Any]]:
    box: dict[str, Any] = {}

    def go() -> None:
        try:
            box["report"] = launch(*args, **kw)
        except BaseException as exc:  # reported by the test
            box["error"] = exc

    worker = threading.Thread(target=go)
    worker.start()
    return worker, box


def test_a_peer_without_the_teams_certificate_cannot_connect(tmp_path: Path, keys: Path) -> None:
    rogue = tmp_path / "rogue"
    init_team(rogue, "sec")
    issue(rogue, "vehicle-2")
    ep = f"tls/127.0.0.1:{free_port()}"
    sc = load_preset("paper-experiment").replace(duration=4.0)
    cfg = RuntimeConfig(team="sec", clock="realtime", listen=(ep,), connect=(ep,), keys=str(keys))
    worker, box = _launch_in_thread(_case(tmp_path, sc), tmp_path / "out", cfg)
    base = {"team": "sec", "endpoint": ep, "duration": 3.0, "keys": str(keys)}
    peers = [
        # no client certificate at all
        _hostile(tmp_path, {**base, "ca": str(keys / "ca.pem")}),
        # a certificate for "vehicle-2" from another authority
        _hostile(tmp_path, {**base, "ca": str(rogue / "ca.pem"), "cert": str(rogue /
                 "vehicle-2.pem"), "key": str(rogue / "vehicle-2.key")}),
    ]  # fmt: skip
    results = [json.loads(p.communicate(timeout=60)[0]) for p in peers]
    worker.join(timeout=90)
    assert "report" in box, box
    for got in results:
        assert got["received"] == 0, got
    assert box["report"].health.ok, box["report"].health.problems


def test_a_peer_with_vehicle_2s_certificate_cannot_speak_for_others(
    tmp_path: Path, keys: Path
) -> None:
    sc = EXPERIMENT.replace(duration=30.0)
    ep = f"tls/127.0.0.1:{free_port()}"
    cfg = RuntimeConfig(team="sec", listen=(ep,), connect=(ep,), keys=str(keys))
    worker, box = _launch_in_thread(_case(tmp_path, sc), tmp_path / "out", cfg)
    spec = {
        "team": "sec",
        "endpoint": ep,
        "duration": 6.0,
        "keys": str(keys),
        "sign": True,
        "ca": str(keys / "ca.pem"),
        "cert": str(keys / "vehicle-2.pem"),
        "key": str(keys / "vehicle-2.key"),
    }
    peer = _hostile(tmp_path, spec)
    got = json.loads(peer.communicate(timeout=60)[0])
    worker.join(timeout=90)
    report = box["report"]
    assert got["opened"] and got["published"] > 100, got
    # Each forgery refused and counted where the access control let it through.
    sec = report.health.security
    assert sec["sender"] > 0 and sec["future"] > 0 and sec["unauthorized"] > 0, sec
    # Zenoh's access control dropped what it sent on others' keys: a forged cmd/3 would
    # reach the world, a forged clock/0 agent 2, as "unauthorized".
    assert report.world["rejected"]["unauthorized"] == 0
    assert report.agents[2][0]["rejected"]["unauthorized"] == 0
    assert any(p.startswith("security:") for p in report.health.problems)
    assert report.world["complete"]
    assert int(sum(report.world["commands_clipped"].values())) == 0
    # None of it reached the run: it equals the clean lock-step run (== simulate).
    assert_same_run(report.result, simulate(sc), atol=1e-9)


# ----------------------------------------------------------------- the CLI
def test_secured_launch_from_the_cli_equals_simulate(tmp_path: Path, keys: Path) -> None:
    out = tmp_path / "out"
    sc = EXPERIMENT
    done = _cli("launch", str(_case(tmp_path, sc)), "--team", "sec", "--keys", str(keys),
                "--out", str(out), "--no-plots")  # fmt: skip
    assert done.returncode == 0, done.stderr
    runtime = json.loads((out / "runtime.json").read_text())
    assert runtime["health"]["ok"] and runtime["config"]["listen"][0].startswith("tls/")
    assert_same_run(load_result(out), simulate(sc), atol=1e-9)
    # Each agent wrote its summary (on leaving) within a second of the world's "done".
    world_end = (out / "logs" / "world.json").stat().st_mtime
    for i in (1, 2, 3):
        assert (out / "logs" / f"agent-{i}.json").stat().st_mtime - world_end < 1.0


def test_failures_to_bind_connect_or_write_are_one_line(tmp_path: Path, keys: Path) -> None:
    case = str(_case(tmp_path, EXPERIMENT))
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        cases = [
            (("world", case, "--listen", f"tcp/127.0.0.1:{port}"), "--listen"),
            (("launch", case, "--listen", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "o")),
             "world"),
        ]  # fmt: skip
        results = [(_cli(*args, timeout=60), field) for args, field in cases]
    afile = tmp_path / "a-file"
    afile.write_text("x")
    # Zenoh configurations that would widen an unkeyed team's exposure.
    scouting = tmp_path / "scouting.json5"
    scouting.write_text("{scouting: {multicast: {enabled: true}}}")
    wide = tmp_path / "wide.json5"
    wide.write_text("{plugins: {rest: {http_port: 8000}}}")
    more = [
        (("launch", case, "--out", str(afile)), "--out"),
        (("launch", case, "--out", str(tmp_path / "o2"), "--listen", "tcp/0.0.0.0:7447"),
         "encircle keys init"),
        (("world", case, "--connect", "tcp/127.0.0.2:7447", "--listen", "tcp/192.0.2.1:1"),
         "--listen"),
        (("launch", case, "--out", str(tmp_path / "o3"), "--listen", "tcp/127.0.0.1:0"),
         "fixed port"),
        (("launch", case, "--out", str(tmp_path / "o4"), "--listen", "tcp/127.0.0.1:7999",
          "--connect", "tcp/127.0.0.1:7998"), "--connect"),
        (("launch", case, "--out", str(tmp_path / "o5"), "--keys", str(tmp_path / "nokeys")),
         "encircle keys"),
        (("launch", case, "--out", str(tmp_path / "o6"), "--keys", str(keys), "--listen",
          "tcp/127.0.0.1:7997"), "tls/"),
        (("keys", "issue", str(tmp_path / "nokeys"), "--world"), "keys init"),
        (("world", case, "--zenoh-config", str(afile)), "--zenoh-config"),
        (("launch", case, "--out", str(tmp_path / "o7"), "--zenoh-config", str(scouting)),
         "scouting/multicast/enabled"),
        (("agent", case, "--vehicle", "1", "--zenoh-config", str(wide)), "plugins"),
        (("keys", "issue", str(keys), "--world", "--vehicle", "2"), "exactly one"),
    ]  # fmt: skip
    # Independent commands, mostly start-up time: run three at a time.
    with ThreadPoolExecutor(max_workers=3) as pool:
        runs = list(pool.map(lambda case: _cli(*case[0], timeout=60), more))
    results += [(done, field) for done, (_, field) in zip(runs, more, strict=True)]
    for done, field in results:
        assert done.returncode == 2, (done.args, done.stdout, done.stderr)
        lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
        assert field in lines[0], (field, lines[0])


@pytest.mark.parametrize(("change", "field"), UNSUPPORTED, ids=["exact", "estimated"])
def test_launch_refuses_what_it_does_not_run_of_a_changing_team(
    tmp_path: Path, change: dict[str, Any], field: str
) -> None:
    data = CHANGING.to_dict()
    for path, value in change.items():
        set_path(data, path, value)
    case = tmp_path / "case.json"
    case.write_text(json.dumps(data), encoding="utf-8")
    done = _cli("launch", str(case), "--out", str(tmp_path / "out"), "--no-plots", timeout=60)
    assert done.returncode == 2, done.stderr
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"{field}:" in lines[0], lines[0]


def test_a_zenoh_configuration_file_is_the_base(tmp_path: Path) -> None:
    from encircle.runtime.transport import ZenohTransport

    conf = tmp_path / "zenoh.json5"
    conf.write_text('{mode: "peer", scouting: {multicast: {enabled: false}}}', encoding="utf-8")
    ep = f"tcp/127.0.0.1:{free_port()}"
    net = ZenohTransport([ep], [], base=str(conf))
    try:
        net.subscribe("encircle/z/**")
        net.publish("encircle/z/clock/0", b"x")
        assert net.receive(5.0) == ("encircle/z/clock/0", b"x")
        with socket.create_connection(("127.0.0.1", int(ep.rpartition(":")[2])), timeout=2):
            pass  # it listens where the options say
    finally:
        net.close()


def test_keys_commands_make_a_team(tmp_path: Path) -> None:
    d = tmp_path / "k"
    assert _cli("keys", "init", str(d), "--team", "x").returncode == 0
    assert _cli("keys", "issue", str(d), "--vehicle", "1", "--host", "robot1.lan").returncode == 0
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((d / "vehicle-1.pem").read_bytes())
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert sans.get_values_for_type(x509.DNSName) == ["robot1.lan"]
    assert cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value == "vehicle-1"
    assert (d / "vehicle-1.key").stat().st_mode & 0o077 == 0
    again = _cli("keys", "issue", str(d), "--vehicle", "1")
    assert again.returncode == 2 and "exists already" in again.stderr


# ----------------------------------------------------------------- process lifetime
def _start_launcher(
    tmp_path: Path, duration: float, *extra: str
) -> tuple[subprocess.Popen[str], Path]:
    sc = load_preset("paper-experiment").replace(duration=duration)
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": SRC}
    proc = subprocess.Popen(
        [sys.executable, "-m", "encircle.cli", "launch", str(_case(tmp_path, sc)), "--clock",
         "realtime", "--out", str(out), "--no-plots", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    return proc, out


def _children(out: Path, count: int, timeout: float) -> dict[int, tuple[int, str]]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = _team_processes(str(out / "logs"))
        if len(found) >= count:
            return found
        time.sleep(0.05)
    raise AssertionError(f"the team did not start: {found}")


@pytest.mark.parametrize(
    "sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name
)
def test_a_signalled_launcher_leaves_no_process_behind(tmp_path: Path, sig: signal.Signals) -> None:
    proc, out = _start_launcher(tmp_path, 8.0)
    try:
        children = _children(out, 4, timeout=30)  # the world and three agents
        pgids = {pg for pg, _ in children.values()}
        assert len(pgids) == 1 and os.getpgid(proc.pid) not in pgids  # one group, their own
        if sig != signal.SIGKILL:
            # SIGINT and SIGTERM once the run is under way (there is something to save);
            # SIGKILL at any time from the start, start-up included.
            end = time.monotonic() + 30
            while not (out / "logs" / "world.npz").exists() and time.monotonic() < end:
                time.sleep(0.05)
        time.sleep(random.Random(int(sig)).uniform(0.2, 3.0))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
        _wait_gone(str(out / "logs"), pgids, timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    if sig == signal.SIGKILL:
        # The launcher saved nothing; `encircle recover` builds the result from the record
        # the world saved (when the kill came before the first checkpoint: one line, exit 2).
        done = _cli("recover", str(out), "--no-plots", timeout=60)
        if done.returncode == 2:  # killed before the world saved a step: nothing to recover
            assert "no launched run" in done.stderr, done.stderr
            assert len(done.stderr.strip().splitlines()) == 1, done.stderr
            return
        assert done.returncode == EXIT_UNHEALTHY, done.stderr
        assert "unhealthy: launcher: it ended without saving" in done.stderr
        recovered = load_result(out)
        assert 0 < recovered.time.size and np.isfinite(recovered.data["x"]).all()
        health = json.loads((out / "runtime.json").read_text())["health"]
        assert not health["ok"]
        return
    assert proc.returncode == 128 + int(sig), err
    assert "Traceback" not in err and "interrupted" in err
    partial = load_result(out)
    assert not partial.complete and 0 < partial.time.size
    assert np.isfinite(partial.data["x"]).all()
    health = json.loads((out / "runtime.json").read_text())["health"]
    assert health["interrupted"] == int(sig)


def test_agents_leave_when_the_world_dies(tmp_path: Path) -> None:
    """The world killed outright: every agent leaves because the world's liveliness token
    went, before the world's silence (the idle timeout, the fallback) could end it.

    The order of events, not a wall-clock bound: on a loaded machine the agents may take
    longer than any fixed second to be scheduled, but the reason each one gives, and that
    it left before its own idle timeout, hold however slow the machine is.
    """
    idle = 10.0  # --idle-timeout's default: the world's silence that would end an agent
    proc, out = _start_launcher(tmp_path, 20.0, "--idle-timeout", str(idle))
    try:
        children = _children(out, 4, timeout=30)
        world = next(pid for pid in children if "world.npz" in
                     Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace"))  # fmt: skip
        end = time.monotonic() + 30
        while not (out / "logs" / "world.npz").exists() and time.monotonic() < end:
            time.sleep(0.05)  # the run is under way once the first checkpoint is there
        time.sleep(1.5)
        os.kill(world, signal.SIGKILL)
        killed = time.monotonic()
        agents = {pid for pid in children if pid != world}
        while time.monotonic() - killed < 3 * idle and any(
            p in _team_processes(str(out)) for p in agents
        ):
            time.sleep(0.02)
        gone_after = time.monotonic() - killed
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # Each agent's log says why it left: the token, never the silence.
    logs = sorted((out / "logs").glob("agent-*.log"))
    assert len(logs) == len(agents), logs
    for log in logs:
        text = log.read_text(errors="replace")
        assert "world_gone" in text and "world_silent" not in text, (log.name, text[-2000:])
    # ... and left before the silence could have ended it (the fallback's own bound).
    assert gone_after < idle, gone_after
    # The world's last checkpoint is saved as a partial result; the run is unhealthy.
    assert proc.returncode == EXIT_UNHEALTHY and "Traceback" not in err, err
    assert "world exit -9" in err
    partial = load_result(out)
    assert not partial.complete and partial.time.size > 10
    # The health line counts what was saved (the world left no summary).
    assert f"({partial.time.size} steps recorded; the world left no summary)" in err, err


def test_an_unhealthy_run_exits_with_its_own_status(tmp_path: Path) -> None:
    """Commands beyond a hard limit are clipped and counted; the launcher says so and exits 4."""
    out = tmp_path / "out"
    done = _cli("launch", str(_case(tmp_path, EXPERIMENT)), "--max-speed", "0.05", "--out",
                str(out), "--no-plots")  # fmt: skip
    assert done.returncode == EXIT_UNHEALTHY == 4, done.stderr
    problems = [ln for ln in done.stderr.splitlines() if ln.startswith("unhealthy:")]
    assert len(problems) == 1 and "clipped" in problems[0], done.stderr
    health = json.loads((out / "runtime.json").read_text())["health"]
    assert health["commands_clipped"] > 0 and not health["ok"]
    assert np.abs(load_result(out).data["v"]).max() <= 0.05


# ----------------------------------------------------------------- an outsider without keys
OUTSIDER = textwrap.dedent(
    """
    import json, sys, time
    import zenoh

    spec = json.loads(sys.argv[1])
    team, ep = spec["team"], spec["endpoint"]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    session = zenoh.open(conf)
    last = {}
    session.declare_subscriber(f"encircle/{team}/**",
                               lambda s: last.__setitem__(str(s.key_expr),
                                                          json.loads(s.payload.to_bytes())))
    k = lambda kind, who: f"encircle/{team}/{kind}/{who}"
    end = time.monotonic() + 60
    while time.monotonic() < end and (last.get(k("clock", 0), {}).get("tick", -1) < 5
                                      or k("state", 1) not in last):
        time.sleep(0.01)
    tick = last[k("clock", 0)]["tick"]
    put = lambda key, obj: session.put(key, json.dumps(obj).encode())
    head = {"schema": 1, "team": team, "stamp": time.time(), "t": 0.2 * tick}
    # A takeover of vehicle 3: well-formed commands under a newer boot.
    for n in range(3):
        put(k("cmd", 3), {**head, "type": "cmd", "src": 3, "boot": time.time_ns(), "seq": 1,
                          "tick": tick + n, "v": 0.3, "omega": 1.0, "u": [0.3, 0.0],
                          "R": [0.0, 0.0]})
        time.sleep(0.2)
    # Vehicle 1's real boot with a huge sequence number.
    real = last[k("state", 1)]
    put(k("state", 1), {**real, "seq": real["seq"] + 10**9, "r_vv": [40.0, 40.0]})
    # The clock's "done" from a second world.
    put(k("clock", 0), {**head, "type": "clock", "src": 0, "boot": time.time_ns(), "seq": 1,
                        "tick": tick, "done": True})
    # A 1 MB field, and a burst of small garbage on one key.
    session.put(k("state", 1), b'{"type":"state","team":"' + b"x" * 2**20 + b'"}')
    for n in range(5000):
        session.put(k("hello", 2), b"garbage %d" % n)
    time.sleep(0.5)
    session.close()
    print(json.dumps({"tick": tick}))
    """
)


def test_an_outsider_without_keys_is_seen_and_named(tmp_path: Path) -> None:
    """Without keys, an outsider on loopback takes over vehicle 3 with a newer boot,
    sends vehicle 1's boot with a huge sequence number, a second world's ``done``, a
    1 MB field and a burst of garbage. The world stops vehicle 3 and the health names
    the identities; nobody stops early; the records stay small."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = load_preset("paper-experiment").replace(duration=5.0)
    cfg = RuntimeConfig(team="out", clock="realtime", listen=(ep,), connect=(ep,))
    worker, box = _launch_in_thread(_case(tmp_path, sc), tmp_path / "out", cfg)
    script = tmp_path / "outsider.py"
    script.write_text(OUTSIDER, encoding="utf-8")
    peer = subprocess.run(
        [sys.executable, str(script), json.dumps({"team": "out", "endpoint": ep})],
        capture_output=True, text=True, timeout=90, env={**os.environ, "PYTHONPATH": SRC},
    )  # fmt: skip
    worker.join(timeout=90)
    assert peer.returncode == 0, peer.stderr
    report = box["report"]
    health = report.health
    assert report.world["complete"] and not health.ok
    lines = "\n".join(health.problems)
    assert "identity: vehicle-3" in lines and "conflict" in lines, lines
    assert "identity: vehicle-1" in lines and "jump" in lines, lines
    assert health.security["rate"] > 0 and health.security["oversize"] > 0, health.security
    assert 3 in report.world["conflicts"]
    # Vehicle 3 is stopped from its conflict on; the others ran to the end.
    v3 = report.result.data["v"][0, -20:, 2]
    assert np.all(v3 == 0.0)
    for i in (1, 2):
        assert report.agents[i][0]["ticks_computed"] >= report.world["ticks"] - 3
        assert report.world["missed_deadlines"][str(i)] <= 2
        assert report.agents[i][0]["rejected"]["conflict"] >= 1  # the second world
    size = (tmp_path / "out" / "runtime.json").stat().st_size
    assert size < 200_000, size


# ----------------------------------------------------------------- a stolen vehicle key
LIAR = textwrap.dedent(
    """
    import json, sys, time
    import zenoh
    from encircle.runtime.keys import Keyring
    from encircle.runtime.messages import Message, encode

    spec = json.loads(sys.argv[1])
    team, ep, d = spec["team"], spec["endpoint"], spec["keys"]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", '["tls/127.0.0.1:0"]')
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("transport/link/tls", json.dumps({
        "root_ca_certificate": d + "/ca.pem", "enable_mtls": True,
        "connect_private_key": d + "/vehicle-2.key", "connect_certificate": d + "/vehicle-2.pem",
        "listen_private_key": d + "/vehicle-2.key", "listen_certificate": d + "/vehicle-2.pem"}))
    session = zenoh.open(conf)
    ring = Keyring(d, "vehicle-2")
    heard = []
    session.declare_subscriber(f"encircle/{team}/**", lambda s: heard.append(time.monotonic()))
    key = f"encircle/{team}/state/2"
    boot, seq, sent = time.time_ns(), 0, 0
    lie = {"r_vv": [1e5, 1e5], "R": [1.0, 0.0], "u": [0.0, 0.0], "xc": [1e5, 1e5],
           "meas": [1e5, 1e5]}
    end = time.monotonic() + spec["duration"]
    while time.monotonic() < end:
        time.sleep(0.02)
        if not heard:
            continue
        if time.monotonic() - heard[-1] > 3.0:
            break  # the run is over
        seq += 1
        msg = Message("state", team, 2, boot, seq, time.time(), 0, 0.0, lie)
        session.put(key, ring.seal(key, encode(msg)))
        sent += 1
    session.close()
    print(json.dumps({"sent": sent}))
    """
)


def test_a_stolen_vehicle_key_is_isolated_and_named(tmp_path: Path, keys: Path) -> None:
    """The holder of vehicle 2's key signs states of vehicle 2 at 1e5 m (r_vv, the filter
    state, the measurement) under a new boot. Vehicles 1 and 3 refuse them (implausible)
    or see two sources for vehicle 2 (its real agent speaks too), and isolate it; nothing
    absurd reaches the plant; the health names vehicle 2."""
    sc = EXPERIMENT.replace(duration=10.0)
    ep = f"tls/127.0.0.1:{free_port()}"
    cfg = RuntimeConfig(team="sec", clock="realtime", listen=(ep,), connect=(ep,), keys=str(keys))
    script = tmp_path / "liar.py"
    script.write_text(LIAR, encoding="utf-8")
    spec = {"team": "sec", "endpoint": ep, "keys": str(keys), "duration": 80.0}
    # Started first, like the agents will be: Zenoh's gossip then links it to them.
    peer = subprocess.Popen(
        [sys.executable, str(script), json.dumps(spec)],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": SRC},
    )  # fmt: skip
    worker, box = _launch_in_thread(_case(tmp_path, sc), tmp_path / "out", cfg)
    out, _ = peer.communicate(timeout=120)
    worker.join(timeout=90)
    report = box["report"]
    assert report.world["complete"] and not report.health.ok, out
    for j in (1, 3):
        assert report.agents[j][0]["isolated"].keys() == {"2"}, report.agents[j][0]
    lines = "\n".join(report.health.problems)
    assert "vehicle-2" in lines and "agent 1, agent 3" in lines, lines
    data = report.result.data
    assert np.isfinite(data["x"]).all() and np.abs(data["x"]).max() < 20.0
    assert int(sum(report.world["commands_clipped"].values())) == 0
