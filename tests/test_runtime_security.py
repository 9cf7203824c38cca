"""The runtime's defences, in process: schemas, keys and signatures, freshness, command bounds.

A secured team runs on an in-memory bus with every node holding its keys; a
hostile sender injects what a peer with vehicle 2's certificate (or with no
key at all) could put on the network. Faults (delay, duplication) and a
restarted leader are here too, since they share the freshness rules.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cases import team_keys
from encircle import simulate
from encircle.errors import ScenarioError
from encircle.runtime import Agent, Faults, LocalBus, Message, NodeIO, RuntimeConfig
from encircle.runtime.keys import Keyring, init_team, issue
from encircle.runtime.messages import (
    BOOT_SKEW,
    MAX_RATE,
    ROS2_NAMES,
    SECURITY_REASONS,
    SEQ_WINDOW,
    Rejected,
    SequenceGuard,
    encode,
    key,
    ros2_msg,
)
from encircle.scenario import Scenario, load_preset
from test_runtime import EXPERIMENT, FIVE, LocalRun, assert_same_run, needs_zenoh

DOCS = Path(__file__).resolve().parents[1] / "docs" / "ros2"


# ------------------------------------------------------------------ schemas
def test_msg_files_are_what_the_schemas_generate() -> None:
    files = {p.stem: p.read_text(encoding="utf-8") for p in DOCS.glob("*.msg")}
    assert set(files) == set(ROS2_NAMES.values())
    for model, name in ROS2_NAMES.items():
        assert files[name] == ros2_msg(model), name


def test_unknown_fields_and_huge_integers_are_malformed() -> None:
    from encircle.runtime import decode

    m = Message("state", "blue", 1, 5, 1, 1.0, 3, 0.6, {"r_vv": [0, 1], "R": [1, 0], "u": [0, 0]})
    obj = json.loads(encode(m))
    for bad in ({**obj, "extra": 1}, {**obj, "seq": 2**64}, {**obj, "tick": True}):
        with pytest.raises(Rejected) as info:
            decode(json.dumps(bad).encode(), key("blue", "state", 1), "blue")
        assert info.value.reason == "malformed"


# ------------------------------------------------------------------ keys
@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return team_keys(tmp_path_factory.mktemp("keys"), "blue", 6)


def test_keys_issue_refuses_overwriting_and_bad_identities(keys: Path) -> None:
    with pytest.raises(ScenarioError, match="exists already"):
        issue(keys, "world")
    with pytest.raises(ScenarioError, match="identity"):
        issue(keys, "camera")
    with pytest.raises(ScenarioError, match="encircle keys init"):
        issue(keys / "nowhere", "world")


def test_signatures_bind_sender_key_and_content(keys: Path, tmp_path: Path) -> None:
    v2, world = Keyring(keys, "vehicle-2"), Keyring(keys, "world")
    payload = b'{"x":1}'
    sealed = v2.seal("encircle/blue/state/2", payload)
    assert world.open("encircle/blue/state/2", sealed, "vehicle-2") == payload
    cases = {
        "unsigned": ("encircle/blue/state/2", payload, "vehicle-2"),
        "unauthorized": ("encircle/blue/state/3", sealed, "vehicle-3"),
        "signature": ("encircle/blue/state/3", sealed, "vehicle-2"),  # moved to another key
    }
    for reason, (k, data, who) in cases.items():
        with pytest.raises(ValueError, match=reason):
            world.open(k, data, who)
    forged = sealed.replace(b'"x":1', b'"x":2')
    with pytest.raises(ValueError, match="signature"):
        world.open("encircle/blue/state/2", forged, "vehicle-2")
    # A certificate from another authority is not part of the team.
    other = tmp_path / "other"
    init_team(other, "red")
    issue(other, "vehicle-3")
    (keys / "intruder.pem").write_bytes((other / "vehicle-3.pem").read_bytes())
    try:
        assert "vehicle-3" in Keyring(keys, "world").identities
        assert Keyring(other, "vehicle-3").identities == {"vehicle-3"}
        rogue = Keyring(other, "vehicle-3").seal("encircle/blue/state/3", payload)
        with pytest.raises(ValueError, match="signature"):
            world.open("encircle/blue/state/3", rogue, "vehicle-3")
    finally:
        (keys / "intruder.pem").unlink()
    with pytest.raises(ScenarioError, match="encircle keys issue"):
        Keyring(keys, "vehicle-9")


# ------------------------------------------------------------------ endpoints
def test_a_launched_teams_endpoints_are_derived_or_refused() -> None:
    from encircle.runtime.launch import team_endpoints

    cfg = team_endpoints(RuntimeConfig(listen=("tcp/0.0.0.0:7500",), insecure=True))
    assert cfg.connect == ("tcp/127.0.0.1:7500",)
    cfg = team_endpoints(RuntimeConfig(connect=("tcp/127.0.0.1:7501",)))
    assert cfg.listen == ("tcp/127.0.0.1:7501",)
    auto = team_endpoints(RuntimeConfig(keys="k"))
    assert auto.listen == auto.connect and auto.listen[0].startswith("tls/127.0.0.1:")
    for bad in (
        RuntimeConfig(listen=("tcp/127.0.0.1:0",)),
        RuntimeConfig(listen=("tcp/127.0.0.1:7502",), connect=("tcp/127.0.0.1:7503",)),
    ):
        with pytest.raises(ScenarioError):
            team_endpoints(bad)
    with pytest.raises(ScenarioError, match="encircle keys init"):
        RuntimeConfig(listen=("tcp/0.0.0.0:7500",))
    with pytest.raises(ScenarioError, match="tls/ or quic/"):
        RuntimeConfig(keys="k", connect=("tcp/127.0.0.1:7500",))


def test_insecure_is_allowed_loudly() -> None:
    from encircle.runtime.launch import insecure_warning

    exposed = RuntimeConfig(connect=("tcp/192.0.2.1:7447",), insecure=True)
    warning = insecure_warning(exposed)
    assert warning is not None and "192.0.2.1" in warning and "forge" in warning
    assert insecure_warning(RuntimeConfig()) is None
    assert insecure_warning(RuntimeConfig(keys="k", connect=("tls/192.0.2.1:7447",))) is None


@needs_zenoh
def test_a_zenoh_configuration_cannot_widen_exposure(tmp_path: Path) -> None:
    """Every setting of a Zenoh file that would reach beyond loopback without keys (or
    over links keys do not secure) is found; --insecure allows them, with the warning."""
    from encircle.runtime.launch import insecure_warning
    from encircle.runtime.transport import file_exposure

    def found(text: str, secured: bool = False, listen: tuple[str, ...] = ()) -> list[str]:
        path = tmp_path / "z.json5"
        path.write_text(text, encoding="utf-8")
        return file_exposure(str(path), listen or ["tcp/127.0.0.1:0"], [], secured)

    lo = '{connect: {endpoints: ["tcp/[::1]:7"]}}'
    assert found(lo) == [] and found("{mode: 'router'}") == []
    assert found("{scouting: {multicast: {enabled: false}}, " + lo[1:]) == []
    # Zenoh's own default listens on every interface: the runtime always gives endpoints.
    assert "[::]" in found("{}", listen=("tcp/[::]:0",))[0]
    assert "scouting/multicast/enabled" in found("{scouting: {multicast: {enabled: true}}}")[0]
    assert "0.0.0.0" in found('{connect: {endpoints: ["tcp/0.0.0.0:7447"]}}')[0]
    assert "10.0.0.2" in found('{connect: {endpoints: {peer: ["tcp/10.0.0.2:7447"]}}}')[0]
    assert "plugins" in found("{plugins: {rest: {http_port: 8000}}}")[0]
    # With keys every link must be one they secure; off loopback is then fine.
    tls = ("tls/127.0.0.1:0",)
    assert found('{connect: {endpoints: ["tls/10.0.0.2:7447"]}}', True, tls) == []
    assert "tls/" in found('{connect: {endpoints: ["tcp/127.0.0.1:7447"]}}', True, tls)[0]
    conf = tmp_path / "scout.json5"
    conf.write_text("{scouting: {multicast: {enabled: true}}}", encoding="utf-8")
    warning = insecure_warning(RuntimeConfig(zenoh_config=str(conf), insecure=True))
    assert warning is not None and "scouting/multicast/enabled" in warning
    with pytest.raises(ScenarioError, match=r"^--zenoh-config: refusing scouting"):
        from encircle.runtime.launch import launch

        launch(EXPERIMENT, tmp_path / "out", RuntimeConfig(zenoh_config=str(conf)))


# ------------------------------------------------------------------ freshness
def _state(boot: int, seq: int, tick: int = 1, src: int = 1, stamp: float = 1.0) -> Message:
    body = {"r_vv": [0.0, 1.0], "R": [1.0, 0.0], "u": [0.0, 0.0]}
    return Message("state", "blue", src, boot, seq, stamp, tick, 0.1, body)


def _refused(guard: SequenceGuard, k: str, msg: Message) -> str:
    with pytest.raises(Rejected) as info:
        guard.accept(k, msg)
    return info.value.reason


def test_a_huge_boot_does_not_lock_out_the_real_sender() -> None:
    now = 10**18
    guard = SequenceGuard(wall_ns=lambda: now)
    k = key("blue", "state", 1)
    assert guard.accept(k, _state(now - 100, 1))
    for boot in (now + BOOT_SKEW + 1, 2**63 - 1):
        assert _refused(guard, k, _state(boot, 1)) == "future"
    assert _refused(guard, k, _state(now - 100, 2, stamp=(now + BOOT_SKEW) / 1e9 + 1)) == "future"
    assert guard.accept(k, _state(now - 100, 2))  # the real sender goes on
    assert _refused(guard, k, _state(now - 100, 2)) == "replayed"
    assert guard.accept(k, _state(now, 1))  # a real restart: a later boot, seq from 1
    assert _refused(guard, k, _state(now - 100, 2)) == "replayed"  # an old message again


def test_two_sources_for_one_identity_and_sequence_jumps_are_refused() -> None:
    """A second boot that speaks while the first one does, a world that "restarts", and a
    sequence number beyond the window are identity refusals; none moves the window."""
    now, clock = 10**18, [0.0]
    guard = SequenceGuard(wall_ns=lambda: now, clock=lambda: clock[0])
    k = key("blue", "state", 1)
    assert guard.accept(k, _state(now - 10**9, 1))
    assert guard.accept(k, _state(now + 10**9, 1))  # a later boot (within the skew) takes over
    # ... and the real one, still running, is a second source, every time it speaks.
    assert _refused(guard, k, _state(now - 10**9, 2)) == "conflict"
    assert _refused(guard, k, _state(now - 10**9, 3)) == "conflict"
    assert _refused(guard, k, _state(now - 10**9, 1)) == "replayed"  # what it said before
    # The world never restarts within a run.
    w = key("blue", "clock", 0)
    clk = Message("clock", "blue", 0, now - 5, 1, 1.0, 3, 0.3, {"done": False})
    assert guard.accept(w, clk)
    later = Message("clock", "blue", 0, now, 1, 1.0, 3, 0.3, {"done": True})
    assert _refused(guard, w, later) == "conflict"
    # A jump: at most SEQ_WINDOW plus MAX_RATE per second since the newest.
    j = key("blue", "state", 2)
    assert guard.accept(j, _state(now, 1, src=2))
    assert _refused(guard, j, _state(now, 2 + SEQ_WINDOW, src=2)) == "jump"
    assert _refused(guard, j, _state(now, 10**12, src=2)) == "jump"
    assert guard.accept(j, _state(now, 1 + SEQ_WINDOW, src=2))  # lost messages leave gaps
    clock[0] += 1.0
    assert guard.accept(j, _state(now, 1 + 2 * SEQ_WINDOW + MAX_RATE, src=2))
    # A first contact may not be further than the rate allows since the sender's boot.
    f = key("blue", "state", 3)
    assert _refused(guard, f, _state(now - 10**9, 10**9, src=3)) == "jump"
    assert guard.accept(f, _state(now - 10**9, 3 * MAX_RATE, src=3))  # a late joiner


# ------------------------------------------------------------------ secured runs
class Once:
    """A hook that calls ``action(now)`` once, at the first instant of ``run``'s tick
    ``tick``; ``done`` says whether it has."""

    def __init__(self, run: LocalRun, tick: int, action: Callable[[float], None]) -> None:
        self.run, self.tick, self.action, self.done = run, tick, action, False

    def __call__(self, now: float) -> None:
        if not self.done and self.run.world.tick == self.tick:
            self.done = True
            self.action(now)


class Team(LocalRun):
    """A world and N agents on a LocalBus, each with its keys when ``keys`` is given."""

    def __init__(
        self, sc: Scenario, cfg: RuntimeConfig, keys: Path | None = None, fault_seed: int = 1
    ) -> None:
        super().__init__(sc, cfg, fault_seed=fault_seed, keys=keys)

    def once_at(self, tick: int) -> Callable[[Callable[[float], None]], Once]:
        """Make ``action`` a hook that runs once, at the first instant of the world's ``tick``."""
        return lambda action: Once(self, tick, action)

    def refused(self) -> dict[str, int]:
        total = dict.fromkeys(SECURITY_REASONS, 0)
        for node in [self.world, *self.agents.values()]:
            for reason in SECURITY_REASONS:
                total[reason] += node.rejected[reason]
        return total


def test_secured_lockstep_equals_simulate(keys: Path) -> None:
    team = Team(EXPERIMENT, RuntimeConfig(team="blue", keys=str(keys)), keys)
    team.run()
    assert team.world.done
    assert_same_run(team.world.result(), simulate(EXPERIMENT), atol=1e-12)
    assert sum(team.refused().values()) == 0
    payload = team.bus.tap[-1][1]
    assert b"\nworld " in payload  # the world signs


def _forge(kind: str, src: int, boot: int, seq: int, tick: int, body: dict[str, Any]) -> bytes:
    return encode(Message(kind, "blue", src, boot, seq, 1.0, tick, 0.1 * tick, body))


def test_a_peer_with_vehicle_2s_key_cannot_speak_for_others(keys: Path) -> None:
    """Everything vehicle 2's key can forge is refused and counted; the run is unchanged."""
    cfg = RuntimeConfig(team="blue", keys=str(keys))
    team = Team(EXPERIMENT, cfg, keys)
    hostile = Keyring(keys, "vehicle-2")
    now_ns = 2**62
    state_body = {"r_vv": [50.0, 50.0], "R": [0.0, 0.0], "u": [9.0, 9.0]}
    cmd_body = {"v": 1e300, "omega": -1e300, "u": [1e300, 0.0], "R": [0.0, 0.0]}
    expected = dict.fromkeys(SECURITY_REASONS, 0)

    @team.once_at(20)
    def attack(now: float) -> None:
        big = 10**9
        forged = [
            # as vehicle 3, signed with vehicle 2's key
            ("unauthorized", key("blue", "state", 3), _forge("state", 3, 1, big, 20, state_body)),
            ("unauthorized", key("blue", "cmd", 3), _forge("cmd", 3, 1, big, 20, cmd_body)),
            # as the world: an observation, and "done" on the clock
            ("unauthorized", key("blue", "obs", 1), _forge("obs", 0, 1, big, 21, {
                "pose": [9.0, 9.0, 0.0]})),
            ("unauthorized", key("blue", "clock", 0), _forge("clock", 0, 1, big, 20, {
                "done": True})),
            # as itself, with a boot far in the future (would lock out the real vehicle 2)
            ("future", key("blue", "state", 2), _forge("state", 2, now_ns, 1, 20, state_body)),
            ("future", key("blue", "cmd", 2), _forge("cmd", 2, now_ns, 1, 20, cmd_body)),
        ]  # fmt: skip
        for reason, k, payload in forged:
            receivers = 1 if "/cmd/" in k else None
            n = receivers or _subscribers(team, k)
            expected[reason] += n
            team.bus.inject(k, hostile.seal(k, payload))
        # A real message with a new sequence number (its signature no longer verifies),
        # and one with no signature at all. (A plain copy of a real message is a replay,
        # refused before any signature check.)
        real = next(p for k, p in reversed(team.bus.tap) if k == key("blue", "state", 1))
        body, _, trailer = real.rpartition(b"\n")
        seq = json.loads(body)["seq"]
        tampered = body.replace(b'"seq":%d' % seq, b'"seq":%d' % (seq + 1))
        team.bus.inject(key("blue", "state", 1), tampered + b"\n" + trailer)
        expected["signature"] += _subscribers(team, key("blue", "state", 1))
        team.bus.inject(key("blue", "state", 1), tampered)
        expected["unsigned"] += _subscribers(team, key("blue", "state", 1))

    team.run(hook=attack)
    assert attack.done
    got = team.refused()
    assert got == expected, (got, expected)
    assert sum(got.values()) >= 8
    assert_same_run(team.world.result(), simulate(EXPERIMENT), atol=1e-9)
    assert int(team.world.clipped.sum()) == 0


def _subscribers(team: Team, k: str) -> int:
    from encircle.runtime.transport import key_matches

    return sum(
        any(key_matches(p, k) for p in node.net.patterns)
        for node in [team.world, *team.agents.values()]
    )


def test_replays_and_huge_boots_do_not_lock_out_the_real_sender() -> None:
    """Without keys: a replayed message and a huge boot are refused; vehicle 1 goes on."""
    team = Team(EXPERIMENT, RuntimeConfig(team="blue"))

    @team.once_at(15)
    def attack(now: float) -> None:
        k = key("blue", "state", 1)
        real = [p for kk, p in team.bus.tap if kk == k]
        new = json.loads(real[-1])
        for payload in (real[-1], real[-2]):
            team.bus.inject(k, payload)
        huge = {**new, "boot": 2**63 - 1, "seq": 1, "r_vv": [40.0, 40.0]}
        team.bus.inject(k, json.dumps(huge).encode())
        ahead = {**new, "seq": new["seq"] + 10**6, "tick": new["tick"] + 10**6}
        team.bus.inject(k, json.dumps(ahead).encode())
        obs = next(p for kk, p in reversed(team.bus.tap) if kk == key("blue", "obs", 2))
        far = {**json.loads(obs), "seq": 10**9, "tick": 10**6}
        team.bus.inject(key("blue", "obs", 2), json.dumps(far).encode())

    team.run(hook=attack)
    agent2 = team.agents[2]  # in-neighbour of vehicle 1
    assert agent2.rejected["replayed"] + agent2.rejected["out_of_order"] == 2
    assert agent2.rejected["future"] == 1 and agent2.rejected["ahead"] == 2
    assert_same_run(team.world.result(), simulate(EXPERIMENT), atol=1e-12)


def test_the_world_bounds_every_command() -> None:
    """A huge (finite) command is clipped to the vehicle's limits; huge vectors are refused."""
    sc = EXPERIMENT
    team = Team(sc, RuntimeConfig(team="blue"))

    @team.once_at(10)
    def attack(now: float) -> None:
        k = key("blue", "cmd", 1)
        real = json.loads(next(p for kk, p in reversed(team.bus.tap) if kk == k))
        tick = team.world.tick
        huge = {**real, "seq": real["seq"] + 10, "tick": tick, "v": 1e300, "omega": 1e300}
        team.bus.inject(k, json.dumps(huge).encode())
        vec = {**real, "seq": real["seq"] + 11, "tick": tick, "u": [1e300, 0.0]}
        team.bus.inject(k, json.dumps(vec).encode())

    team.run(hook=attack)
    w = team.world
    res = w.result()
    assert attack.done and w.done
    assert w.clipped[0] >= 1 and w.rejected["bounds"] == 1
    for name in ("x", "y", "theta", "v", "omega", "u_x"):
        assert np.isfinite(res.data[name]).all(), name
    vp = w.plan.vehicle
    limit = min(w.config.max_speed, math.inf if vp.v_max is None else vp.v_max)
    assert np.abs(res.data["v"]).max() <= limit
    assert np.abs(res.data["theta"]).max() < 100.0


def test_ticks_far_ahead_of_the_world_are_refused() -> None:
    team = Team(EXPERIMENT, RuntimeConfig(team="blue"))

    @team.once_at(5)
    def attack(now: float) -> None:
        k = key("blue", "cmd", 2)
        real = json.loads(next(p for kk, p in reversed(team.bus.tap) if kk == k))
        team.bus.inject(k, json.dumps({**real, "seq": 10**6, "tick": 10**6}).encode())

    team.run(hook=attack)
    assert team.world.rejected["ahead"] == 1
    assert_same_run(team.world.result(), simulate(EXPERIMENT), atol=1e-12)


# ------------------------------------------------------------------ faults
def test_duplicated_messages_are_refused_and_change_nothing() -> None:
    cfg = RuntimeConfig(faults=Faults(duplicate=0.3))
    team = Team(FIVE, cfg, fault_seed=4)
    team.run()
    dup = sum(a.net.counts["duplicated"] for a in team.agents.values())
    assert dup > 50
    replayed = sum(n.rejected["replayed"] for n in [team.world, *team.agents.values()])
    assert replayed >= dup  # each copy of a state reaches every out-neighbour
    assert_same_run(team.world.result(), simulate(FIVE), atol=1e-12)


def test_delays_within_the_waits_change_nothing() -> None:
    cfg = RuntimeConfig(deadline=1.0, faults=Faults(delay=0.3, delay_time=0.05))
    team = Team(FIVE, cfg, fault_seed=5)
    team.run()
    delayed = sum(a.net.counts["delayed"] for a in team.agents.values())
    assert delayed > 50
    assert sum(team.world.missed) == 0
    assert_same_run(team.world.result(), simulate(FIVE), atol=1e-12)


def test_delays_beyond_the_deadline_are_deterministic_and_counted() -> None:
    sc = load_preset("paper-experiment").replace(duration=12.0)
    cfg = RuntimeConfig(deadline=0.1, wait=0.05, faults=Faults(delay=0.2, delay_time=0.3))
    runs = [Team(sc, cfg, fault_seed=6) for _ in range(2)]
    for r in runs:
        r.run()
    a, b = (r.world.result() for r in runs)
    np.testing.assert_array_equal(a.data["x"], b.data["x"])
    w = runs[0].world
    assert w.done and sum(w.missed) > 5
    assert np.isfinite(a.data["x"]).all()
    err = np.abs(a.errors["err_radius"][0])
    assert err[-1].max() < err[0].max()


def test_a_restarted_leader_rejoins_with_its_filter_state() -> None:
    sc = FIVE
    cfg = RuntimeConfig(deadline=0.2, stale_ticks=3)
    team = Team(sc, cfg)
    state: dict[str, Any] = {}

    def hold() -> None:
        state["held"] = team.world.xc[0].copy()

    team.run(hook=team.restart(1, at=30, down=6, state=state, before=hold))
    assert team.world.done and "back" in state
    k = key("default", "state", 1)
    first = next(json.loads(p) for kk, p in team.bus.tap[state["tap"] :] if kk == k)
    assert first["boot"] == 2
    # Its filter starts from the state of its last command, not from a raw measurement.
    np.testing.assert_array_equal(first["xc"], state["held"])
    assert not np.allclose(first["xc"], first["meas"])
    events = [(e["event"], e.get("vehicle")) for e in team.world.events]
    assert ("vehicle_resumed", 1) in events
    assert team.agents[1].ticks_computed > 10


def test_a_takeover_a_sequence_jump_and_a_forged_clock_are_identity_refusals() -> None:
    """Without keys, at tick 10: commands for vehicle 3 under a newer boot (a takeover),
    vehicle 1's real boot with a huge sequence number, and the clock's ``done`` under a
    second world boot and with a huge tick. The world stops vehicle 3 (it cannot tell
    which source is real) and names it; vehicle 1 is not shut out; nobody stops early."""
    team = Team(EXPERIMENT, RuntimeConfig(team="blue"))

    @team.once_at(10)
    def attack(now: float) -> None:
        k1 = key("blue", "state", 1)
        real = json.loads(next(p for kk, p in reversed(team.bus.tap) if kk == k1))
        huge = {**real, "seq": real["seq"] + 10**9, "r_vv": [40.0, 40.0]}
        team.bus.inject(k1, json.dumps(huge).encode())
        k3 = key("blue", "cmd", 3)
        takeover = {"v": 0.5, "omega": 1.0, "u": [0.5, 0.0], "R": [0.0, 0.0]}
        team.bus.inject(k3, _forge("cmd", 3, 5, 1, team.world.tick, takeover))
        kc = key("blue", "clock", 0)
        team.bus.inject(kc, _forge("clock", 0, 5, 1, team.world.tick, {"done": True}))
        clk = json.loads(next(p for kk, p in reversed(team.bus.tap) if kk == kc))
        far = {**clk, "seq": clk["seq"] + 5, "tick": 10**6, "done": True}
        team.bus.inject(kc, json.dumps(far).encode())

    team.run(hook=attack)
    w = team.world
    assert attack.done and w.done and w.phase == "finished"
    assert all(a.ticks_computed > 40 for a in team.agents.values())  # nobody stopped early
    # Vehicle 3: its real agent spoke after the takeover; the world stopped it and says so.
    assert w.rejected["conflict"] >= 1 and 3 in w.conflicted
    assert w.summary()["refused_from"]["vehicle-3"]["conflict"] >= 1
    stop = [e for e in w.events if e["event"] == "vehicle_stopped" and e.get("reason")]
    assert [e["vehicle"] for e in stop] == [3]
    v3 = w.result().data["v"][0, :, 2]
    assert np.all(v3[-50:] == 0.0) and w.missed[2] == 0
    # Vehicle 1's huge sequence number was refused at its out-neighbour, not recorded.
    a2 = team.agents[2]
    assert a2.rejected["jump"] == 1 and a2.summary()["refused_from"]["vehicle-1"]["jump"] == 1
    assert not [e for e in a2.events if e["event"] == "neighbour_dropped"]
    # The forged clock: a second world (conflict) and a tick after the run's end (ahead).
    for a in team.agents.values():
        assert a.rejected["conflict"] == 1 and a.rejected["ahead"] == 1, a.rejected
    # The other vehicles ran as they would have: vehicle 3 stopping changes their inputs,
    # but nothing the attacker sent reached them.
    assert np.isfinite(w.result().data["x"]).all()


# ------------------------------------------------------------------ a compromised vehicle
class Compromised(Agent):
    """Vehicle ``i``'s own agent, taken over from ``start`` on: every state it sends
    carries ``lie`` (over the real values), through its own transport (and keys)."""

    def __init__(self, *args: Any, start: int, lie: dict[str, Any], **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.start_tick, self.lie = start, lie

    def send(self, kind: str, dest: int | str, tick: int, t: float, body: dict[str, Any]) -> None:
        if kind == "state" and tick >= self.start_tick:
            body = {**body, **{k: v for k, v in self.lie.items() if k in body or k == "r_vv"}}
        super().send(kind, dest, tick, t, body)


def test_a_compromised_vehicle_is_refused_isolated_and_named() -> None:
    """Vehicle 2 of the paper's team (the middle of the path 1-2-3) sends, from tick 10,
    r_vv, the filter state and the measurement at 1e5 m. Vehicles 1 and 3 refuse every
    such state (``implausible``), isolate vehicle 2 after ISOLATE_AFTER of them, and keep
    enclosing the target: their C1 error over the last quarter stays under 0.1 m = 0.1 xi
    (the bound of a lossy run; unchecked, this attack moved them 10-54 m away). Their
    filters now fuse one measurement instead of two, so the noise floor rises (0.042 m
    against 0.019 m attack-free, seed 0): the price of losing the link."""
    from encircle.runtime.launch import _identity_lines
    from encircle.runtime.plausible import ISOLATE_AFTER

    sc = load_preset("paper-experiment").replace(duration=30.0)
    clean = Team(sc, RuntimeConfig())
    clean.run()
    team = Team(sc, RuntimeConfig())
    team.bus.detach(team.agents[2])
    lie = {"r_vv": [1e5, 1e5], "xc": [1e5, 1e5], "meas": [1e5, 1e5]}
    io = NodeIO(team.net(2), boot=2, log=team.lines.append)
    team.agents[2] = Compromised(sc, 2, team.cfg, io, start=10, lie=lie)
    team.bus.attach(team.agents[2])
    team.run()
    assert team.world.done
    for j in (1, 3):
        a = team.agents[j]
        assert a.rejected["implausible"] == ISOLATE_AFTER, a.rejected
        assert a.isolated == {2: "implausible"}
        ev = next(e for e in a.events if e["event"] == "neighbour_isolated")
        assert ev["neighbour"] == 2 and ev["tick"] == 10 + ISOLATE_AFTER - 1
    lines = _identity_lines(
        team.world.summary(), {i: [a.summary()] for i, a in team.agents.items()}
    )
    assert lines == [
        f"implausible: vehicle-2 sent {2 * ISOLATE_AFTER} messages no honest run produces; "
        "isolated by agent 1, agent 3"
    ]
    got, ref = (r.world.result().errors["err_radius"][0] for r in (team, clean))
    tail = slice(-got.shape[0] // 4, None)
    for j in (0, 2):
        worst, base = np.abs(got[tail, j]).max(), np.abs(ref[tail, j]).max()
        assert worst < 0.1 and base < 0.1, (j, worst, base)
    assert int(team.world.clipped.sum()) == 0


# ------------------------------------------------------------------ W-MSR
#: Six vehicles on the complete graph (3-robust), leaders 1-3, speed limits that make
#: the plausibility bounds tight.
ROBUST = FIVE.replace(
    **{
        "name": "robust", "duration": 8.0, "vehicles.count": 6,
        "vehicles.v_max": 1.0, "vehicles.omega_max": 3.0,
        "graph": {"edges": [["target", 1], ["target", 2], ["target", 3]]
                  + [[i, j] for i in range(1, 7) for j in range(i + 1, 7)],
                  "undirected": True},
    }
)  # fmt: skip


class Liar(Agent):
    """A compromised follower whose states pass every plausibility check: from tick 5 its
    claimed r_vv runs away diagonally at 0.9 of the speed bound, its u is a steady 3 m/s."""

    origin: list[float] | None = None

    def send(self, kind: str, dest: int | str, tick: int, t: float, body: dict[str, Any]) -> None:
        if kind == "state" and tick >= 5:
            if self.origin is None:
                self.origin = list(body["r_vv"])
            run = 0.9 * self.plausible.bounds.speed * self.period * (tick - 5) / math.sqrt(2)
            body = {**body, "r_vv": [self.origin[0] + run, self.origin[1] + run],
                    "u": [3.0, 3.0]}  # fmt: skip
        super().send(kind, dest, tick, t, body)


def _c1(sc: Scenario, cfg: RuntimeConfig, liar: int | None) -> tuple[float, Team]:
    team = Team(sc, cfg)
    if liar is not None:
        team.bus.detach(team.agents[liar])
        io = NodeIO(team.net(liar), boot=2, log=team.lines.append)
        team.agents[liar] = Liar(sc, liar, cfg, io)
        team.bus.attach(team.agents[liar])
    team.run()
    err = np.abs(team.world.result().errors["err_radius"][0])
    honest = [i - 1 for i in team.agents if i != liar]
    return float(err[-err.shape[0] // 4 :, honest].max()), team


def test_w_msr_keeps_a_robust_team_enclosing_under_a_plausible_liar() -> None:
    """F = 1 on a 3-robust graph: a compromised follower (6) whose lies pass every check
    moves the plain law's honest vehicles far off the circle; with W-MSR their C1 error
    stays within 2x of the attack-free run. W-MSR on a graph that is not robust enough is
    refused in one line."""
    assert ROBUST.network.robustness() == 3
    clean, _ = _c1(ROBUST, RuntimeConfig(), None)
    plain, team = _c1(ROBUST, RuntimeConfig(), 6)
    assert sum(a.rejected["implausible"] for a in team.agents.values()) == 0  # plausible lies
    resilient, team = _c1(ROBUST, RuntimeConfig(resilient=1), 6)
    assert sum(a.rejected["implausible"] for a in team.agents.values()) == 0
    assert resilient <= 2 * clean, (resilient, clean, plain)
    assert plain > 5 * clean, (resilient, clean, plain)
    with pytest.raises(ScenarioError, match=r"^--resilient: got F = 1, expected .* 3-robust"):
        Agent(EXPERIMENT, 1, RuntimeConfig(resilient=1), NodeIO(LocalBus().transport(), boot=1))
