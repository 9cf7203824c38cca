"""Measure the consensus filter's error against its gain k_c and the leader graph's density.

Six leaders see a target moving in a straight line at nu = 0.06 m/s through
noisy sensors (W = 0.01 I m^2, a new sample every T_p = 0.2 s, held in
between). For each leader graph and gain the script measures, by running the
filter alone (``encircle.simulate_filter``: the filter does not depend on the
vehicles), the RMS over leaders and the second half of a 60 s run of the
estimate error ``x_i - r_obj``:

* total: noise on, target moving;
* lag: noise off, target moving (the deterministic part);
* noise: noise on, target still (the random part);
* predicted noise: ``encircle.analysis.filter_noise_rms`` (steady-state Lyapunov).

Every graph sees the same noise samples (same seeds, common random numbers).
Writes ``docs/figures/noise_tradeoff.png`` and ``docs/figures/noise_tradeoff.csv``
and prints a Markdown table. Run from the repository root:

    python docs/scripts/noise_tradeoff.py [--trials 8]
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import encircle
from encircle.analysis import filter_noise_rms
from encircle.filters import FilterOperators

M = 6
RING = [[i, i % M + 1] for i in range(1, M + 1)]
GRAPHS: dict[str, list[list[int]]] = {
    "no edges": [],
    "path": [[i, i + 1] for i in range(1, M)],
    "ring": RING,
    "ring+chords": [*RING, [1, 4], [2, 5], [3, 6]],
    "complete": [[i, j] for i in range(1, M + 1) for j in range(i + 1, M + 1)],
}
GAINS = [0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0]
COV = 0.01
SPEED = 0.06
PERIOD = 0.2


def scenario(edges: list[list[int]], gain: float, cov: float, speed: float) -> encircle.Scenario:
    return encircle.load_scenario(
        {
            "duration": 60.0,
            "dt": 0.02,
            "seed": 2024,
            "vehicles": {"count": M, "initial_poses": [[0.0, 0.0, 0.0]] * M},
            "graph": {
                "edges": [["target", i] for i in range(1, M + 1)] + edges,
                "undirected": True,
            },
            "target": {"motion": "line", "speed": speed},
            "filter": {"enabled": True, "gain": gain},
            "sensor": {"covariance": cov, "period": PERIOD},
        }
    )


def rms(sc: encircle.Scenario, trials: int) -> tuple[float, float]:
    """Mean over trials of the per-trial RMS, and its standard error."""
    values = encircle.simulate_filter(sc, trials=trials).rms(start=0.5)
    return float(values.mean()), float(values.std(ddof=1) / np.sqrt(trials)) if trials > 1 else 0.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=8, help="seeds per point")
    args = parser.parse_args()
    root = Path(__file__).resolve().parent.parent / "figures"
    root.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()

    rows = []
    for name, edges in GRAPHS.items():
        for k in GAINS:
            total, total_se = rms(scenario(edges, k, COV, SPEED), args.trials)
            lag, _ = rms(scenario(edges, k, 0.0, SPEED), 1)
            noise, noise_se = rms(scenario(edges, k, COV, 0.0), args.trials)
            sc = scenario(edges, k, COV, 0.0)
            ops = FilterOperators(sc.network, k)
            pred = float(np.sqrt(np.mean(filter_noise_rms(ops, sc.covariance, PERIOD, sc.dt) ** 2)))
            lam = float(np.min(ops.eigenvalues.real))
            rows.append(
                {
                    "graph": name,
                    "edges": len(edges),
                    "k_c": k,
                    "lambda_min": lam,
                    "total": total,
                    "total_se": total_se,
                    "lag": lag,
                    "noise": noise,
                    "noise_se": noise_se,
                    "noise_predicted": pred,
                    "epsilon_38": SPEED * np.sqrt(M) / (k * lam),
                }
            )
    elapsed = time.perf_counter() - start

    with (root / "noise_tradeoff.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)

    print(f"{len(rows)} points, {args.trials} seeds each, {elapsed:.1f} s\n")
    print("| graph | k_c | total (m) | lag (m) | noise (m) | noise predicted (m) |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['graph']} | {r['k_c']:g} | {r['total']:.4f} ± {r['total_se']:.4f} | "
            f"{r['lag']:.4f} | {r['noise']:.4f} | {r['noise_predicted']:.4f} |"
        )

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for c, name in zip(colors, GRAPHS, strict=False):
        sel = [r for r in rows if r["graph"] == name]
        ks = [r["k_c"] for r in sel]
        ax1.plot(ks, [r["total"] for r in sel], "-o", color=c, label=f"{name}: total")
        ax1.plot(ks, [r["lag"] for r in sel], "--", color=c, lw=1)
        ax1.plot(ks, [r["noise"] for r in sel], ":", color=c, lw=1.5)
    ax1.plot([], [], "k--", lw=1, label="lag (noise off)")
    ax1.plot([], [], "k:", lw=1.5, label="noise (target still)")
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel("filter gain $k_c$ (1/s)")
    ax1.set_ylabel("RMS estimate error (m)")
    ax1.set_title(f"6 leaders, W = {COV} I, $T_p$ = {PERIOD} s, ν = {SPEED} m/s")
    ax1.legend(fontsize=7, ncol=2)
    names = list(GRAPHS)
    x = np.arange(len(names))
    for c, k in zip(colors, [0.5, 1.0, 10.0, 50.0], strict=False):
        sel = [next(r for r in rows if r["graph"] == n and r["k_c"] == k) for n in names]
        ax2.plot(x, [r["noise"] for r in sel], "o-", color=c, label=f"noise, $k_c$ = {k:g}")
        ax2.plot(x, [r["noise_predicted"] for r in sel], "x", color=c, ms=8)
    ax2.set_xticks(x, names)
    ax2.set_ylabel("RMS error from noise (m)")
    ax2.set_title("noise vs leader-graph density (x: predicted)")
    ax2.legend(fontsize=8)
    fig.savefig(root / "noise_tradeoff.png", dpi=130)
    print(f"\nwrote {root / 'noise_tradeoff.png'} and {root / 'noise_tradeoff.csv'}")
    closed_loop(args.trials)


def closed_loop(trials: int) -> None:
    """Paper Case 1 (two leaders) with the filter on and off: formation errors."""
    base = encircle.load_scenario("paper-sim-case1").replace(duration=40.0, dt=0.02)
    print(f"\nCase 1 closed loop, 40 s, {trials} trials (mean over trials of the final errors)")
    print("| filter | W | C1 radius (m) | C2 spacing (rad) | C3 heading (rad) | filter_rmse (m) |")
    print("|---|---|---:|---:|---:|---:|")
    for enabled in (False, True):
        for cov in (COV, 0.0):
            sc = base.replace(**{"filter.enabled": enabled, "sensor.covariance": cov})
            m = encircle.simulate(sc, trials=trials).trial_metrics
            cells = [
                f"{float(np.mean(m[k])):.4f}"
                for k in (
                    "final_max_abs_err_radius",
                    "final_max_abs_err_spacing",
                    "final_max_abs_err_heading",
                )
            ]
            frm = f"{float(np.mean(m['filter_rmse'])):.4f}" if enabled else "-"
            print(
                f"| {'on' if enabled else 'off'} | {cov:g} I | " + " | ".join(cells) + f" | {frm} |"
            )


if __name__ == "__main__":
    main()
