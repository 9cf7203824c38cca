"""Floods against a launched team (not a test): what the honest vehicles keep.

Launches the paper's experiment team (the world and three agents, real time,
T_s = 0.2 s) over Zenoh on loopback, and runs beside it one flooding peer:

* ``garbage``: an outsider on an unkeyed team publishing small garbage (not JSON)
  at ``--rate`` messages per second, spread over every key the team listens on
  (states, commands, hellos, observations, the clock);
* ``signed``: the holder of vehicle 2's key on a secured team publishing signed,
  well-formed, fresh states and commands of vehicle 2 (a new sequence number each,
  so that every one costs its receivers a signature check) at ``--signed-rate``;
* ``none``: the same team without a flood (the reference).

For each, the world's missed deadlines per honest vehicle (1 and 3 under the
signed flood, whose vehicle 2 is the attacker's) as a share of the ticks, the
messages the receivers' rate limits dropped and the run's wall time.

    python benchmarks/runtime_flood.py [--duration 20] [--rate 10000] [--signed-rate 2500]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

from encircle.runtime import RuntimeConfig, launch
from encircle.runtime.keys import identity, init_team, issue
from encircle.runtime.launch import free_port
from encircle.scenario import load_preset

FLOODER = textwrap.dedent(
    """
    import json, sys, time
    import zenoh

    spec = json.loads(sys.argv[1])
    team, ep, rate = spec["team"], spec["endpoint"], spec["rate"]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    proto = ep.partition("/")[0]
    conf.insert_json5("listen/endpoints", json.dumps([proto + "/127.0.0.1:0"]))
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    ring = None
    if spec.get("keys"):
        from encircle.runtime.keys import Keyring
        from encircle.runtime.messages import Message, encode

        d = spec["keys"]
        conf.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": d + "/ca.pem", "enable_mtls": True,
            "connect_private_key": d + "/vehicle-2.key",
            "connect_certificate": d + "/vehicle-2.pem",
            "listen_private_key": d + "/vehicle-2.key",
            "listen_certificate": d + "/vehicle-2.pem"}))
        ring = Keyring(d, "vehicle-2")
    session = zenoh.open(conf)
    k = lambda kind, who: f"encircle/{team}/{kind}/{who}"
    if ring is None:
        keys = [k(kind, i) for kind in ("state", "cmd", "hello", "obs") for i in (1, 2, 3)]
        keys.append(k("clock", 0))
    else:
        keys = [k("state", 2), k("cmd", 2)]
    pubs = [session.declare_publisher(key) for key in keys]
    boot = time.time_ns()
    state = {"r_vv": [0.0, 0.0], "R": [0.0, 0.0], "u": [0.0, 0.0]}
    cmd = {"v": 0.0, "omega": 0.0, "u": [0.0, 0.0], "R": [0.0, 0.0]}
    sent, start, seq = 0, time.monotonic(), 0
    end = start + spec["duration"]
    while time.monotonic() < end:
        # Publish in batches of 50, paced to the rate.
        for _ in range(50):
            n = sent % len(pubs)
            if ring is None:
                payload = b"garbage %d" % sent
            else:
                seq += 1
                kind, body = ("state", state) if n == 0 else ("cmd", cmd)
                msg = Message(kind, team, 2, boot, seq, time.time(), 0, 0.0, body)
                payload = ring.seal(keys[n], encode(msg))
            pubs[n].put(payload)
            sent += 1
        ahead = sent / rate - (time.monotonic() - start)
        if ahead > 0:
            time.sleep(ahead)
    session.close()
    print(json.dumps({"sent": sent, "seconds": time.monotonic() - start}))
    """
)


def run(case: str, duration: float, rate: float, tmp: Path) -> dict[str, Any]:
    """One launch under flood ``case``; its row of the table."""
    ep_proto = "tls" if case == "signed" else "tcp"
    ep = f"{ep_proto}/127.0.0.1:{free_port()}"
    keys = None
    if case == "signed":
        keys = tmp / "keys"
        init_team(keys, "flood")
        for src in range(4):
            issue(keys, identity(src))
    cfg = RuntimeConfig(
        team="flood", clock="realtime", listen=(ep,), connect=(ep,),
        keys=None if keys is None else str(keys),
    )  # fmt: skip
    sc = load_preset("paper-experiment").replace(duration=duration)
    box: dict[str, Any] = {}
    worker = threading.Thread(target=lambda: box.update(report=launch(sc, tmp / case, cfg)))
    t0 = time.monotonic()
    worker.start()
    flood = None
    if case != "none":
        time.sleep(3.0)  # the team starts; the flood covers the run that follows
        script = tmp / "flooder.py"
        script.write_text(FLOODER, encoding="utf-8")
        spec = {"team": "flood", "endpoint": ep, "rate": rate, "duration": duration + 5.0}
        if keys is not None:
            spec["keys"] = str(keys)
        src = str(Path(__file__).resolve().parents[1] / "src")
        flood = subprocess.Popen(
            [sys.executable, str(script), json.dumps(spec)],
            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": src},
        )  # fmt: skip
    worker.join()
    wall = time.monotonic() - t0
    sent: dict[str, Any] = {}
    if flood is not None:
        flood.terminate()
        out, _ = flood.communicate(timeout=30)
        sent = json.loads(out) if out.strip() else {}
    rep = box["report"]
    w = rep.world
    ticks = int(w["ticks"])
    honest = [1, 3] if case == "signed" else [1, 2, 3]
    missed = {i: int(w["missed_deadlines"][str(i)]) for i in honest}
    nodes = [w, *(s for inc in rep.agents.values() for s in inc)]
    dropped = sum(int(n.get("rejected", {}).get("rate", 0)) for n in nodes)
    refused = sum(sum(int(c) for c in n.get("rejected", {}).values()) for n in nodes)
    return {
        "flood": case,
        "ticks": ticks,
        "worst_missed_share": max(missed.values()) / max(ticks, 1),
        "missed": missed,
        "flood_sent": sent.get("sent", 0),
        "flood_rate": sent.get("sent", 0) / sent["seconds"] if sent.get("seconds") else 0.0,
        "rate_limited": dropped,
        "refused_total": refused,
        "wall_s": wall,
        "runtime_json_bytes": (tmp / case / "runtime.json").stat().st_size,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0, help="run time, s")
    ap.add_argument("--rate", type=float, default=10_000.0, help="garbage messages/s")
    ap.add_argument("--signed-rate", type=float, default=2_500.0, help="signed messages/s")
    ap.add_argument("--cases", nargs="+", default=["none", "garbage", "signed"])
    args = ap.parse_args()
    rows = []
    for case in args.cases:
        with tempfile.TemporaryDirectory() as tmp:
            rate = args.signed_rate if case == "signed" else args.rate
            rows.append(run(case, args.duration, rate, Path(tmp)))
        print(json.dumps(rows[-1]), flush=True)
    print("| flood | sent/s | ticks | worst honest missed | rate-limited | refused | wall (s) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['flood']} | {r['flood_rate']:.0f} | {r['ticks']} | "
            f"{100 * r['worst_missed_share']:.1f} % | {r['rate_limited']} | "
            f"{r['refused_total']} | {r['wall_s']:.1f} |"
        )


if __name__ == "__main__":
    main()
