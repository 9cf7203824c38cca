"""ROS 2 agents (``encircle agent --ros2``) against real rclpy nodes in other processes.

The robots are an emulator of our own (``tests/ros2_nodes.py``: unicycles with a
first-order lag and noise behind ``cmd_vel``, ``odom`` from their own start pose),
not encircle's world. Every test runs on a ROS domain of its own with
localhost-only discovery, so tests in parallel never hear each other.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import fcntl
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from encircle.errors import ScenarioError
from encircle.metrics import FINAL_WINDOW, objective_errors
from encircle.plan import make_plan
from encircle.report import HEADING_TOL, RADIUS_TOL, SPACING_TOL
from encircle.runtime.ros2.frames import (
    Frame,
    Refusals,
    Ros2Options,
    TargetTrack,
    bound_command,
    check_stamped,
    planar_yaw,
    quaternion_of,
)
from encircle.scenario import load_scenario

NODES = Path(__file__).with_name("ros2_nodes.py")

# Four vehicles, two leaders, a ring: on the circle within about 5 s (encircle simulate;
# about 10 s with the delays of a loaded machine),
# with an offset and turn-rate limit that tolerate the commands' delay on a loaded machine.
TEAM = """
name = "ros2-team"
duration = 18.0
dt = 0.01
mode = "sampled"
sample_period = 0.1
seed = 0

[vehicles]
count = 4
offset = [0.3, 0.0]
gain = 1.0
v_max = 0.8
omega_max = 3.0

[formation]
kind = "circle"
radius = 1.0

[target]
motion = "line"
speed = 0.15

[graph]
edges = [["target", 1], ["target", 3], [1, 2], [2, 3], [3, 4], [4, 1]]
undirected = true

[filter]
enabled = true
gain = 8.0

[sensor]
covariance = 0.0001
period = 0.1
"""

# A leader and a follower hearing it (directed: the leader has no neighbour to wait
# for), and the two hearing each other (the safety tests).
SOLO = (
    TEAM.replace("count = 4", "count = 2")
    .replace(
        'edges = [["target", 1], ["target", 3], [1, 2], [2, 3], [3, 4], [4, 1]]',
        'edges = [["target", 1], [1, 2]]',
    )
    .replace("undirected = true", "undirected = false")
    .replace("duration = 18.0", "duration = 60.0")
)
PAIR = SOLO.replace("undirected = false", "undirected = true")

START = [[-1.5, -1.0, 0.3], [-1.0, 1.2, -0.5], [0.5, -1.5, 1.0], [-2.0, 0.3, 0.0]]


@contextlib.contextmanager
def _domain():
    """A ROS domain of this test alone while it runs (and localhost-only discovery,
    below): each domain is held by a lock file, so tests in other processes (the
    workers of ``make test``) never take the same one."""
    for d in range(1, 102):
        fh = open(Path(tempfile.gettempdir()) / f"encircle-ros-domain-{d}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        try:
            yield d
        finally:
            fh.close()
        return
    pytest.fail("no free ROS domain")


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return env


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Procs:
    """Processes of one test, each with its log; all stopped at the end."""

    def __init__(self, tmp: Path, domain: int) -> None:
        self.tmp, self.env, self.procs = tmp, _env(domain), {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        self.procs[name] = p
        return p

    def node(self, name: str, kind: str, cfg: dict) -> subprocess.Popen:
        return self.start(name, [sys.executable, str(NODES), kind, json.dumps(cfg)])

    def agent(self, name: str, scenario: Path, vehicle: int, *args: str) -> subprocess.Popen:
        argv = [sys.executable, "-m", "encircle.cli", "agent", str(scenario), "--vehicle"]
        argv += [str(vehicle), "--ros2", "--summary", str(self.tmp / f"{name}.json"), *args]
        return self.start(name, argv)

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def summary(self, name: str) -> dict:
        return json.loads((self.tmp / f"{name}.json").read_text())

    def stop(self, name: str) -> None:
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        p.wait(20)

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


@pytest.fixture
def procs(tmp_path: Path):
    with _domain() as domain:
        ps = Procs(tmp_path, domain)
        yield ps
        ps.close()


def _scenario(tmp: Path, text: str) -> Path:
    path = tmp / "scenario.toml"
    path.write_text(text)
    return path


def _wait(p: subprocess.Popen, timeout: float) -> int:
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        raise


def _frame(pose: list[float]) -> str:
    return "--transform=" + ",".join(repr(v) for v in pose)


# ----------------------------------------------------------------- without ROS


def test_importing_encircle_loads_no_ros():
    code = (
        "import sys, encircle, encircle.cli, encircle.runtime, encircle.runtime.ros2, "
        "encircle.runtime.ros2.frames\n"
        "from encircle.cli import entry\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('rclpy', 'geometry_msgs', 'nav_msgs', 'rosidl_runtime_py', 'mcap_ros2', 'rosbags'))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_frame_maps_a_robot_pose_into_the_team_frame():
    f = Frame(1.0, 2.0, math.pi / 2)
    x, y, th = f.apply(1.0, 0.0, 0.25)
    assert (x, y, th) == pytest.approx((1.0, 3.0, 0.25 + math.pi / 2))
    assert Frame.parse(f.text()) == f
    for bad in ("1,2", "a,b,c", "1,2,nan", "1,2,3,4"):
        with pytest.raises(ScenarioError, match="--transform"):
            Frame.parse(bad)


@pytest.mark.parametrize("yaw", [0.0, 0.3, -2.0, math.pi - 1e-9, 3.0])
def test_planar_yaw_inverts_quaternion_of(yaw):
    assert planar_yaw(*quaternion_of(yaw)) == pytest.approx(math.remainder(yaw, 2 * math.pi))


def test_planar_yaw_refuses_a_quaternion_that_is_not_a_unit_one():
    assert planar_yaw(0.0, 0.0, 0.0, 0.0) is None
    assert planar_yaw(0.0, 0.0, 0.5, 0.5) is None


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"frame_id": "world"}, "frame"),
        ({"numbers": (math.nan, 0.0)}, "nonfinite"),
        ({"stamp": math.inf}, "nonfinite"),
        ({"position": (2e5, 0.0)}, "range"),
        ({"stamp": 9.0}, "out_of_order"),
        ({"stamp": 10.0}, "out_of_order"),
        ({"stamp": 101.0}, "future"),
        ({"stamp": 99.0, "last_stamp": -math.inf}, "stale"),
        ({}, None),
    ],
)
def test_check_stamped_names_each_refusal(change, reason):
    args = dict(
        topic="/r1/odom", frame_id="odom", expected_frame="odom", stamp=99.9, now=100.0,
        last_stamp=10.0, stale=0.2, numbers=(1.0, 2.0), position=(1.0, 2.0),
    )  # fmt: skip
    args.update(change)
    why = check_stamped(**args)
    assert (why and why[0]) == reason
    if reason == "frame":
        assert "/r1/odom" in why[1] and "'world'" in why[1] and "'odom'" in why[1]


def test_bound_command_clips_and_zeroes():
    assert bound_command(0.5, -1.0, 1.0, 2.0) == (0.5, -1.0, None)
    assert bound_command(3.0, -9.0, 1.0, 2.0) == (1.0, -2.0, "clipped")
    assert bound_command(math.nan, 0.1, 1.0, 2.0) == (0.0, 0.0, "nonfinite")
    assert bound_command(0.1, math.inf, 1.0, 2.0) == (0.0, 0.0, "nonfinite")


def test_target_track_measures_a_line_exactly():
    tr = TargetTrack(window=0.1)
    for k in range(20):
        t = 0.05 * k
        tr.add(t, 1.0 + 0.2 * t, -0.1 * t, None)
    r, v, theta, omega = tr.state()
    assert r == pytest.approx((1.0 + 0.2 * 0.95, -0.095))
    assert v == pytest.approx((0.2, -0.1))
    assert theta == pytest.approx(math.atan2(-0.1, 0.2))
    assert omega == pytest.approx(0.0, abs=1e-9)


def test_refusals_count_every_one_and_log_the_first_of_each():
    lines: list[str] = []
    r = Refusals(lines.append)
    for _ in range(5):
        r.refuse("frame", "/r1/odom", "frame_id 'a', expected 'b'")
    r.refuse("stale", "/r1/odom", "old")
    assert r.as_dict()["frame"] == 5 and r.as_dict()["stale"] == 1
    assert len(lines) == 2


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"pose_type": "gps"}, "--pose-type"),
        ({"target_type": "x"}, "--target-type"),
        ({"stale": 0.0}, "--stale"),
        ({"namespace": "r1"}, "--namespace"),
        ({"namespace": "/1r"}, "--namespace"),
        ({"frame": ""}, "--frame"),
    ],
)
def test_ros2_options_refuse_bad_input(kw, field):
    with pytest.raises(ScenarioError, match=field):
        Ros2Options(**kw)


# ------------------------------------------------------------- real processes


def _enclosure_errors(sc, rec, first_tick):
    """C1-C3 of the emulated robots over the final window of the agents' run."""
    t, poses, tgt = rec["time"], rec["poses"], rec["target"]
    al, be = sc.vehicles.offset
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    xv, yv = poses[..., 0] + al * c - be * s, poses[..., 1] + al * s + be * c
    tx, ty, th = (np.interp(t, tgt[:, 0], tgt[:, j]) for j in (1, 2, 3))
    xo, yo = tx + al * np.cos(th) - be * np.sin(th), ty + al * np.sin(th) + be * np.cos(th)
    r_fixed = make_plan(sc).r_fixed
    angles = np.arctan2(r_fixed[:, 1], r_fixed[:, 0])
    e1, e2, e3 = objective_errors(xv, yv, poses[..., 2], xo, yo, th, sc.formation.radius, angles)
    end = first_tick * sc.sample_period + sc.duration
    w = (t >= end - FINAL_WINDOW * sc.duration) & (t <= end)
    assert w.sum() >= 10
    return (np.abs(e[w]).mean(axis=0).max() for e in (e1, e2, e3))


def test_four_ros2_agents_enclose_emulated_robots_round_a_ros2_target(procs, tmp_path):
    path = _scenario(tmp_path, TEAM)
    sc = load_scenario(path)
    rec = tmp_path / "robots.npz"
    # Robot 4's odometry on another topic, reached by ROS's own remapping.
    procs.node(
        "robots", "robots",
        {"poses": START, "out": str(rec), "duration": 120, "odom_topics": {"4": "/r4/odometry/filtered"}},
    )  # fmt: skip
    procs.node("target", "target", {"speed": 0.15, "duration": 120})
    port, team = _port(), f"ros{os.getpid()}"
    for i in range(1, 5):
        net = ["--connect", f"tcp/127.0.0.1:{port}"]
        if i == 1:
            net += ["--listen", f"tcp/127.0.0.1:{port}"]
        extra = ["--ros-args", "-r", "odom:=/r4/odometry/filtered"] if i == 4 else []
        procs.agent(f"agent{i}", path, i, "--team", team, "--namespace", f"/r{i}",
                    _frame(START[i - 1]), *net, *extra)  # fmt: skip
    for i in range(1, 5):
        assert _wait(procs.procs[f"agent{i}"], 90) == 0, procs.log(f"agent{i}")
    procs.stop("robots")
    z = np.load(rec)
    # The window ends when the first agent stops (the others keep driving).
    first = [procs.summary(f"agent{i}")["ros2"]["first_tick"] for i in range(1, 5)]
    c1, c2, c3 = _enclosure_errors(sc, z, min(first))
    assert c1 < RADIUS_TOL * sc.formation.radius
    assert c2 < SPACING_TOL * 2 * math.pi / 4
    assert c3 < HEADING_TOL
    # What RViz would show: every agent's health, and each leader's circle of radius xi
    # round the virtual target it estimates, near the true one at the end.
    views = json.loads(str(z["views"]))
    assert set(views["diagnostics"]) == {f"encircle/agent {i}" for i in range(1, 5)}
    assert all(d["level"] == 0 for d in views["diagnostics"].values()), views["diagnostics"]
    al = sc.vehicles.offset[0]
    tgt = z["target"]
    for leader in ("1", "3"):
        ring = next(m for m in views["markers"][leader] if m["type"] == 4)
        assert ring["frame"] == "map"
        assert np.hypot(*np.array(ring["points"]).T) == pytest.approx(sc.formation.radius)
        at = views["marked_at"][leader]
        vobj = (np.interp(at, tgt[:, 0], tgt[:, 1]) + al, np.interp(at, tgt[:, 0], tgt[:, 2]))
        assert np.hypot(ring["x"] - vobj[0], ring["y"] - vobj[1]) < 0.1
    cmds = z["commands"]
    assert np.isfinite(cmds).all()
    v_max, omega_max = sc.vehicles.v_max, sc.vehicles.omega_max
    assert np.abs(cmds[:, 2]).max() <= v_max and np.abs(cmds[:, 3]).max() <= omega_max
    for i in range(1, 5):
        mine = cmds[cmds[:, 1] == i]
        assert len(mine) > 50 and (mine[-1, 2:] == 0).all()  # done: the last command is zero
        s = procs.summary(f"agent{i}")
        assert s["ros2"]["stopped"] == "done"
        # Late samples (a loaded machine) may be refused as stale; nothing else is.
        late = ("stale", "out_of_order")
        assert not {r: c for r, c in s["ros2"]["rejected"].items() if c and r not in late}
        assert not {r: c for r, c in s["rejected"].items() if c and r not in late}
        assert "Traceback" not in procs.log(f"agent{i}")


def _commands(rec: Path, vehicle: int = 1) -> np.ndarray:
    z = np.load(rec)
    c = z["commands"]
    return c[c[:, 1] == vehicle]


def _bad_and_stale_poses(procs: Procs, tmp_path: Path) -> None:
    """Pose checks and the stale-pose stop: wrong frame, NaN, old stamps and a wrong
    type on the agent's odom are refused and counted; when the odometry stops, the
    robot gets zero commands, and after --idle-timeout the agent exits (3)."""
    path = _scenario(tmp_path, SOLO)
    rec = tmp_path / "robots.npz"
    stop_file = tmp_path / "stop-odometry"
    procs.node(
        "robots",
        "robots",
        {"poses": [[0.5, -0.5, 0.0]], "out": str(rec), "odom_stop_file": str(stop_file)},
    )
    procs.node("target", "target", {"speed": 0.2, "duration": 120})
    unit = [0.0, 0.0, 0.0, 1.0]
    hostile = [
        {"type": "odom", "frame": "world", "values": [5.0, 5.0, *unit]},
        {"type": "odom", "values": [math.nan, 0.0, *unit]},
        {"type": "odom", "stamp_offset": -5.0, "values": [9.0, 9.0, *unit]},
        {"type": "odom", "values": [1.0, 1.0, 0.0, 0.0, 0.0, 0.0]},
    ]
    procs.node(
        "hostile",
        "publish",
        {"publishers": [{"topic": "/r1/odom", **h} for h in hostile], "duration": 120},
    )
    # Another type on the topic takes a participant of its own (DDS allows one per topic).
    wrong_type = {"topic": "/r1/odom", "type": "pose", "values": [5.0, 5.0, *unit]}
    procs.node("wrong_type", "publish", {"publishers": [wrong_type], "duration": 120})
    agent = procs.agent("agent", path, 1, "--team", f"solo{os.getpid()}", "--namespace", "/r1",
                        _frame([0.5, -0.5, 0.0]), "--idle-timeout", "1.5", "--stale", "0.3")  # fmt: skip
    _drive(procs, "agent", 2.0)
    stop_file.touch()
    silent = time.time()
    status = _wait(agent, 60)
    log = procs.log("agent")
    assert status == 3, log
    procs.stop("robots")
    s = procs.summary("agent")["ros2"]
    assert s["stopped"] == "pose_stale"
    rej = s["rejected"]
    assert rej["frame"] > 0 and rej["nonfinite"] > 0 and rej["range"] > 0 and rej["type"] > 0
    assert rej["stale"] + rej["out_of_order"] > 0
    assert "/r1/odom: frame_id 'world', expected 'odom'" in log
    assert "Traceback" not in log
    c = _commands(rec)
    assert np.isfinite(c).all()
    moving = c[np.abs(c[:, 2]) > 0]
    assert len(moving) > 5  # it drove on the good odometry
    # Once the odometry stopped, nothing but zero.
    stopped_at = moving[:, 0].max()
    assert (c[c[:, 0] > stopped_at][:, 2:] == 0).all() and len(c[c[:, 0] > stopped_at]) > 0
    assert c[-1, 2] == 0 and c[-1, 3] == 0
    # It moved for no more ticks than the pose takes to go stale (0.3 s) and the tick in
    # progress (the agent's ticks are wall-clock instants: a loaded machine cannot stretch
    # them, and the robot's receipt times are not used).
    assert s["last_moving_tick"] <= math.floor(silent / 0.1) + 3 + 1


def _drive(procs: Procs, name: str, seconds: float) -> None:
    """Wait until agent ``name`` has ticked (and then ``seconds`` more)."""
    deadline = time.time() + 60
    while "first_tick" not in procs.log(name):
        assert time.time() < deadline and procs.procs[name].poll() is None, procs.log(name)
        time.sleep(0.2)
    time.sleep(seconds)


def _target_lost_and_sigterm(procs: Procs, tmp_path: Path) -> None:
    """Zero commands once the target is lost, and exit 143 with a zero command on SIGTERM."""
    path = _scenario(tmp_path, SOLO)
    rec = tmp_path / "robots.npz"
    procs.node("robots", "robots", {"poses": [[0.5, -0.5, 0.0]], "out": str(rec)})
    target = procs.node("target", "target", {"speed": 0.2, "duration": 120})
    agent = procs.agent("agent", path, 1, "--team", f"sig{os.getpid()}", "--namespace", "/r1",
                        _frame([0.5, -0.5, 0.0]), "--idle-timeout", "30")  # fmt: skip
    _drive(procs, "agent", 1.5)  # then take the target away
    target.send_signal(signal.SIGTERM)
    target.wait(10)
    lost = time.time()
    while "reason=target_lost" not in procs.log("agent"):
        assert time.time() < lost + 10, procs.log("agent")
        time.sleep(0.1)
    time.sleep(0.5)
    agent.send_signal(signal.SIGTERM)
    assert _wait(agent, 20) == 128 + signal.SIGTERM
    procs.stop("robots")
    s = procs.summary("agent")["ros2"]
    assert s["stopped"] == f"signal-{int(signal.SIGTERM)}" and s["holds"]["target_lost"] >= 1
    c = _commands(rec)
    moving = c[np.abs(c[:, 2]) > 0]
    assert len(moving) > 5
    # No more moving ticks than the staleness bound (2 T_s) and the tick in progress.
    assert s["last_moving_tick"] <= math.floor(lost / 0.1) + 2 + 1
    assert (c[-1, 2:] == 0).all()


def _team_lost(procs: Procs, tmp_path: Path) -> None:
    """Zero commands once the only neighbour's states stop, and exit 3 after --idle-timeout."""
    path = _scenario(tmp_path, PAIR)
    rec = tmp_path / "robots.npz"
    procs.node("robots", "robots", {"poses": [[0.5, -0.5, 0.0], [-0.5, 0.5, 1.0]], "out": str(rec)})
    procs.node("target", "target", {"speed": 0.2, "duration": 120})
    port, team = _port(), f"pair{os.getpid()}"
    net = ["--connect", f"tcp/127.0.0.1:{port}"]
    one = procs.agent("agent1", path, 1, "--team", team, "--namespace", "/r1", *net,
                      "--listen", f"tcp/127.0.0.1:{port}", _frame([0.5, -0.5, 0.0]),
                      "--idle-timeout", "2")  # fmt: skip
    two = procs.agent("agent2", path, 2, "--team", team, "--namespace", "/r2", *net,
                      _frame([-0.5, 0.5, 1.0]))  # fmt: skip
    _drive(procs, "agent1", 0.0)
    _drive(procs, "agent2", 1.5)
    two.kill()  # no goodbye: its states just stop
    killed = time.time()
    assert _wait(one, 30) == 3, procs.log("agent1")
    procs.stop("robots")
    s = procs.summary("agent1")
    assert s["ros2"]["stopped"] == "team_lost"
    c = _commands(rec, 1)
    moving = c[np.abs(c[:, 2]) > 0]
    assert len(moving) > 5
    stale = load_scenario(path).graph.stale_ticks
    # Zero once its neighbour's last state is more than stale_ticks + 1 ticks old: no more
    # moving ticks than that and the tick in progress.
    assert s["ros2"]["last_moving_tick"] <= math.floor(killed / 0.1) + stale + 1 + 1
    assert (c[-1, 2:] == 0).all()


@pytest.mark.parametrize("runs", [(_bad_and_stale_poses, _target_lost_and_sigterm, _team_lost)])
def test_a_ros2_agent_stops_its_robot_whenever_it_cannot_act(runs, tmp_path):
    """The stop cases, each with its processes on a ROS domain of its own, run side by
    side (they mostly wait): bad and stale poses, the target lost and SIGTERM, the team
    lost."""
    with contextlib.ExitStack() as stack:
        cases = []
        for run in runs:
            tmp = tmp_path / run.__name__.strip("_")
            tmp.mkdir()
            procs = Procs(tmp, stack.enter_context(_domain()))
            stack.callback(procs.close)
            cases.append((run, procs, tmp))
        with concurrent.futures.ThreadPoolExecutor(len(cases)) as pool:
            futures = [pool.submit(run, procs, tmp) for run, procs, tmp in cases]
            for f in futures:
                f.result()


def test_the_ros2_world_refuses_bad_commands_floods_and_a_second_publisher(procs, tmp_path):
    """``encircle world --ros2``: a NaN command, a flood and two publishers on one
    vehicle's cmd_vel are refused and counted; only the flooded vehicle, whose
    commands are valid, moves (at most FLOOD of them a period taken)."""
    path = _scenario(tmp_path, TEAM.replace("duration = 18.0", "duration = 5.0"))
    twist = {"type": "twist", "values": [0.2, 0.1]}
    procs.node(
        "nan",
        "publish",
        {
            "publishers": [{**twist, "topic": "/r1/cmd_vel", "values": [math.nan, 0.0]}],
            "duration": 120,
        },
    )
    procs.node(
        "flood",
        "publish",
        {"publishers": [{**twist, "topic": "/r2/cmd_vel"}], "rate": 400.0, "duration": 120},
    )
    procs.node(
        "two", "publish", {"publishers": [{**twist, "topic": "/r3/cmd_vel"}] * 2, "duration": 120}
    )
    # The world after its hostile publishers, so that they meet its whole run.
    world = procs.start(
        "world",
        [sys.executable, "-m", "encircle.cli", "world", str(path), "--ros2",
         "--summary", str(tmp_path / "world.json")],
    )  # fmt: skip
    assert _wait(world, 60) == 0, procs.log("world")
    s = json.loads((tmp_path / "world.json").read_text())
    rej = s["ros2"]["rejected"]
    assert rej["nonfinite"] > 0 and rej["flood"] > 0 and rej["publisher"] > 0, rej
    start, end = np.array(s["initial_pose"]), np.array(s["final_pose"])
    moved = np.hypot(*(end - start)[:, :2].T)
    assert moved[0] == 0 and moved[2] == 0 and moved[3] == 0, moved
    assert 0 < moved[1] <= 0.2 * 5.0 + 1e-9
    assert "Traceback" not in procs.log("world")


def test_ros2_agents_drive_the_ros2_world_as_they_drive_robots(procs, tmp_path):
    """Two ``encircle agent --ros2`` against ``encircle world --ros2`` (default frames:
    the world's odometry is in the team frame) bring its vehicles onto the circle."""
    still = PAIR.replace("speed = 0.15", "speed = 0.0")
    world_sc = tmp_path / "world.toml"
    world_sc.write_text(still)
    agents_sc = tmp_path / "agents.toml"
    agents_sc.write_text(still.replace("duration = 60.0", "duration = 10.0"))
    world = procs.start(
        "world",
        [sys.executable, "-m", "encircle.cli", "world", str(world_sc), "--ros2",
         "--summary", str(tmp_path / "world.json"), "--mcap", str(tmp_path / "world.mcap")],
    )  # fmt: skip
    port, team = _port(), f"sim{os.getpid()}"
    net = ["--connect", f"tcp/127.0.0.1:{port}"]
    procs.agent("agent1", agents_sc, 1, "--team", team, "--namespace", "/r1", *net,
                "--listen", f"tcp/127.0.0.1:{port}")  # fmt: skip
    procs.agent("agent2", agents_sc, 2, "--team", team, "--namespace", "/r2", *net)
    for name in ("agent1", "agent2"):
        assert _wait(procs.procs[name], 90) == 0, procs.log(name)
    world.send_signal(signal.SIGTERM)
    assert _wait(world, 20) == 128 + signal.SIGTERM
    s = json.loads((tmp_path / "world.json").read_text())
    sc = load_scenario(agents_sc)
    pose, target = np.array(s["final_pose"]), np.array(s["final_target"])
    al, be = sc.vehicles.offset
    c, sn = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    vv = pose[:, :2] + np.column_stack([al * c - be * sn, al * sn + be * c])
    # The target stands still, heading 0: the virtual target is the target plus (al, be).
    rel = vv - (target + np.array([al, be]))
    assert np.abs(np.hypot(*rel.T) - sc.formation.radius).max() < RADIUS_TOL * sc.formation.radius
    _check_bag(tmp_path / "world.mcap", load_scenario(world_sc), s)
    spacing = abs(
        math.remainder(
            math.atan2(rel[1, 1], rel[1, 0]) - math.atan2(rel[0, 1], rel[0, 0]), 2 * math.pi
        )
    )
    assert abs(spacing - math.pi) < SPACING_TOL * math.pi


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--ros2", "--transform", "1,2"], "--transform"),
        (["--ros2", "--pose-type", "gps"], "--pose-type"),
        (["--ros2", "--namespace", "r1"], "--namespace"),
        (["--ros-args", "-r", "odom:=x"], "--ros-args"),
    ],
)
def test_bad_ros2_options_exit_2_in_one_line(args, field, capsys):
    from encircle.cli import entry

    with pytest.raises(SystemExit) as exc:
        entry(["agent", "paper-experiment", "--vehicle", "1", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err


def _check_bag(path: Path, sc, summary: dict) -> None:
    """The world's ``--mcap`` read back with rosbags as a ROS 2 bag: its topics and types,
    the clock on the run's grid, the target on the scenario's path and the odometry
    starting at the world's initial poses."""
    from rosbags.highlevel import AnyReader

    from encircle.plan import time_grid

    got: dict[str, list] = {}
    types = {}
    with AnyReader([path]) as reader:
        for conn, t_ns, raw in reader.messages():
            types[conn.topic] = conn.msgtype
            got.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    assert types == {
        "/clock": "rosgraph_msgs/msg/Clock", "/target/pose": "geometry_msgs/msg/PoseStamped",
        "/r1/odom": "nav_msgs/msg/Odometry", "/r2/odom": "nav_msgs/msg/Odometry",
    }  # fmt: skip
    n = len(got["/clock"])
    assert n > 100 and all(len(v) == n for v in got.values())
    grid = time_grid(sc)
    clock = np.array([m.clock.sec + m.clock.nanosec * 1e-9 for _, m in got["/clock"]])
    assert clock == pytest.approx(grid.time[:n], abs=1e-9)
    assert [t for t, _ in got["/clock"]] == [round(x * 1e9) for x in grid.time[:n]]
    r = make_plan(sc).target.evaluate(grid.time).r[:n]
    tgt = np.array([[m.pose.position.x, m.pose.position.y] for _, m in got["/target/pose"]])
    np.testing.assert_allclose(tgt, r, atol=1e-12)
    for i in (1, 2):
        first = got[f"/r{i}/odom"][0][1].pose.pose
        yaw = planar_yaw(
            first.orientation.x, first.orientation.y, first.orientation.z, first.orientation.w
        )
        start = summary["initial_pose"][i - 1]
        assert (first.position.x, first.position.y) == (start[0], start[1])
        assert yaw == pytest.approx(math.remainder(start[2], 2 * math.pi), abs=1e-12)
