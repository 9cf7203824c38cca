"""The paper's experiment with failing links: convergence and final error against the
link-loss probability and against the fraction of time the leaders see the target.

Two sweeps (``encircle.sweep``, the same as ``encircle sweep`` on a sweep file) of
``paper-experiment`` in sampled mode, 20 trials per cell:

* ``graph.link_loss`` from 0 to 0.6 on every link, the vehicles' and the leaders' view
  of the target alike (``target_link_loss`` defaults to ``link_loss``);
* ``graph.target_link_loss`` from 0 to 0.6 with the vehicle links perfect: the leaders
  see the target a fraction 1 - p of the ticks.

Writes ``docs/figures/changing-teams.png`` and ``docs/figures/changing-teams.csv`` and
prints a Markdown table (median and worst trial). Run from the repository root:

    python docs/scripts/changing_teams_study.py [--trials 20] [--workers 0]
"""

from __future__ import annotations

import argparse
import csv
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import encircle

LOSSES = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
METRICS = ("settling_time_radius", "final_max_abs_err_radius", "final_max_abs_err_spacing")
FIGURES = Path(__file__).resolve().parents[1] / "figures"


def run(axis: str, trials: int, workers: int, out: Path) -> dict[str, np.ndarray]:
    """Per-cell median and worst trial of each metric along one axis, arrays (len(LOSSES),)."""
    spec = {"base": "paper-experiment", "trials": trials, "seed": 1, "axes": {axis: LOSSES}}
    ds = encircle.sweep(spec, out / axis.replace(".", "-"), workers=workers)
    rows: dict[str, np.ndarray] = {}
    for name in METRICS:
        values = ds[name].transpose(axis, "trial").values
        rows[f"{name}_median"] = np.nanmedian(values, axis=1)
        rows[f"{name}_worst"] = np.nanmax(values, axis=1)
        rows[f"{name}_unsettled"] = np.isnan(values).sum(axis=1).astype(float)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--workers", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        links = run("graph.link_loss", args.trials, args.workers, Path(tmp))
        target = run("graph.target_link_loss", args.trials, args.workers, Path(tmp))
    FIGURES.mkdir(exist_ok=True)
    with (FIGURES / "changing-teams.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["sweep", "p", *links])
        for label, rows in (("link_loss", links), ("target_link_loss", target)):
            for k, p in enumerate(LOSSES):
                w.writerow([label, p, *(f"{rows[c][k]:.6g}" for c in rows)])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for label, rows, style in (
        ("every link lost with p", links, "o-"),
        ("target view lost with p", target, "s--"),
    ):
        axes[0].plot(LOSSES, rows["settling_time_radius_median"], style, label=f"{label}, median")
        axes[0].plot(LOSSES, rows["settling_time_radius_worst"], style, alpha=0.4, label="worst")
        axes[1].plot(
            LOSSES, rows["final_max_abs_err_radius_median"], style, label=f"{label}, median"
        )
        axes[1].plot(
            LOSSES, rows["final_max_abs_err_radius_worst"], style, alpha=0.4, label="worst"
        )
    axes[0].set(xlabel="loss probability p per tick", ylabel="settling time (C1 within 5 %), s")
    axes[1].set(xlabel="loss probability p per tick", ylabel="final max |C1|, m")
    axes[1].axhline(0.05, color="k", lw=0.8, ls=":")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"paper-experiment, sampled at 0.2 s, {args.trials} trials per point")
    fig.tight_layout()
    fig.savefig(FIGURES / "changing-teams.png", dpi=120)
    print(
        "| sweep | p | settling median (s) | settling worst (s) | unsettled "
        "| final C1 median (m) | worst (m) | final C2 worst (rad) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for label, rows in (("link_loss", links), ("target_link_loss", target)):
        for k, p in enumerate(LOSSES):
            print(
                f"| {label} | {p:g} | {rows['settling_time_radius_median'][k]:.3g} | "
                f"{rows['settling_time_radius_worst'][k]:.3g} | "
                f"{int(rows['settling_time_radius_unsettled'][k])} | "
                f"{rows['final_max_abs_err_radius_median'][k]:.3g} | "
                f"{rows['final_max_abs_err_radius_worst'][k]:.3g} | "
                f"{rows['final_max_abs_err_spacing_worst'][k]:.3g} |"
            )


if __name__ == "__main__":
    main()
