"""Tick latency of the decentralized runtime in real-time mode (not a test).

Launches the world and N agent processes over Zenoh on loopback with the
wall clock and reports, per run, the latency from the world publishing a
tick's observations to its receiving each vehicle's command of that tick
(p50, p99, max over all vehicles and ticks) and the missed deadlines.

    python benchmarks/runtime_latency.py [--duration 20] [--sizes 3 20]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from encircle import load_scenario
from encircle.runtime import RuntimeConfig, launch
from encircle.scenario import load_preset


def team(n: int) -> dict[str, object]:
    """The experiment's settings (T_s = 0.2 s) on an N-ring with every fifth vehicle a leader.

    k = 0.2: a ring of 20 with leaders {1, 2} is unstable at 0.2 s for every gain tried
    (spectral radius > 1); with four leaders and k = 0.2 it is 0.97.
    """
    base = load_preset("paper-experiment").to_dict()
    edges: list[list[int | str]] = [["target", i] for i in range(1, n + 1, 5)]
    edges += [[i, i % n + 1] for i in range(1, n + 1)]
    base.update(name=f"ring-{n}")
    base["vehicles"] = {**base["vehicles"], "count": n, "gain": 0.2}
    base["graph"] = {"edges": edges, "undirected": True}
    return base


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0, help="run time per size, s")
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 20])
    args = ap.parse_args()
    rows = []
    for n in args.sizes:
        spec = load_preset("paper-experiment").to_dict() if n == 3 else team(n)
        sc = load_scenario({**spec, "duration": args.duration})
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.monotonic()
            rep = launch(sc, Path(tmp) / "out", RuntimeConfig(clock="realtime", team=f"bench{n}"))
            wall = time.monotonic() - t0
        w = rep.world
        missed = sum(w["missed_deadlines"].values())
        rows.append(
            {
                "agents": n,
                "ticks": w["ticks"],
                "samples": w["latency_count"],
                "p50_ms": 1e3 * w["latency_p50"],
                "p99_ms": 1e3 * w["latency_p99"],
                "max_ms": 1e3 * w["latency_max"],
                "missed_deadlines": missed,
                "overruns": w["overruns"],
                "launch_wall_s": wall,
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    print("| agents | ticks | p50 (ms) | p99 (ms) | max (ms) | missed deadlines |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['agents']} | {r['ticks']} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | "
            f"{r['max_ms']:.2f} | {r['missed_deadlines']} |"
        )


if __name__ == "__main__":
    main()
