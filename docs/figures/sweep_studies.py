"""Make the figures of docs/sweeps.md from the two built-in studies.

Run the studies first, then this script::

    encircle sweep --study filter-noise --out runs/filter-noise
    encircle sweep --study sampled-stability --out runs/sampled-stability
    python docs/figures/sweep_studies.py runs/filter-noise runs/sampled-stability docs/figures

It prints the numbers quoted in docs/sweeps.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

import encircle
from encircle.sweep.plots import band_plot, heatmap


def filter_noise(folder: Path, out: Path) -> None:
    ds = encircle.load_sweep(folder)
    fig = Figure(figsize=(16, 8), layout="constrained")
    covs = ds["sensor.covariance"].values
    for row, metric in enumerate(("filter_rmse", "final_max_abs_err_radius")):
        for col, _ in enumerate(covs):
            ax = fig.add_subplot(2, len(covs), row * len(covs) + col + 1)
            band_plot(
                ds,
                metric,
                "filter.gain",
                hue="graph.edges",
                ax=ax,
                where={"sensor.covariance": col},
            )
            ax.set_xscale("log")
            ax.set_title(f"W = {covs[col]:g} I (m²)", fontsize="small")
            if col:
                ax.get_legend().remove()
    fig.savefig(out / "sweep-filter-noise.png", dpi=80)
    med = ds.median("trial")
    print("filter-noise: median filter_rmse (m), rows k_c, cols graph; per covariance")
    for i, w in enumerate(covs):
        print(f"  W = {w:g}")
        table = med["filter_rmse"].isel({"sensor.covariance": i}).to_pandas()
        print(table.round(4).to_string())
    print("median C1 error (m) at W = 0.01")
    print(med["final_max_abs_err_radius"].sel({"sensor.covariance": 0.01}).to_pandas().round(4))


def sampled_stability(folder: Path, out: Path) -> None:
    ds = encircle.load_sweep(folder)
    graph = encircle.load_scenario("paper-experiment").network
    ks = np.geomspace(float(ds["vehicles.gain"].min()), float(ds["vehicles.gain"].max()), 60)
    bound = np.array([encircle.max_stable_sample_period(graph, float(k)) for k in ks])
    fig = Figure(figsize=(7.5, 5.5), layout="constrained")
    ax = fig.add_subplot()
    heatmap(
        ds,
        "final_max_abs_err_radius",
        "vehicles.gain",
        "sample_period",
        ax=ax,
        curve=(ks, bound),
        curve_label="max_stable_sample_period(graph, k)",
    )
    ax.set_title("sampled controller, experiment graph: median final C1 error", fontsize="small")
    fig.savefig(out / "sweep-sampled-stability.png", dpi=110)

    err = ds["final_max_abs_err_radius"].median("trial").values
    k_vals, t_vals = ds["vehicles.gain"].values, ds["sample_period"].values
    rho = np.array(
        [[encircle.sampled_spectral_radius(graph, k, t) for t in t_vals] for k in k_vals]
    )
    predicted, converged = rho < 1.0, err < 0.05
    print(
        f"sampled-stability: {predicted.size} cells, predicted stable {predicted.sum()}, "
        f"converged (median C1 < 0.05 m) {converged.sum()}, agree {(predicted == converged).sum()}"
    )
    print(f"  diverged trials (NumericalError): {int(ds['diverged'].sum())}")
    print(f"  k * T_s* = {k_vals[0] * encircle.max_stable_sample_period(graph, k_vals[0]):.4f}")
    for i, k in enumerate(k_vals):
        for j, t in enumerate(t_vals):
            if predicted[i, j] != converged[i, j]:
                print(
                    f"  disagree: k = {k:.3g}, T_s = {t:.3g} s, rho = {rho[i, j]:.3f}, "
                    f"median C1 = {err[i, j]:.3g} m"
                )


if __name__ == "__main__":
    noise_dir, stab_dir, fig_dir = (Path(a) for a in sys.argv[1:4])
    fig_dir.mkdir(parents=True, exist_ok=True)
    filter_noise(noise_dir, fig_dir)
    sampled_stability(stab_dir, fig_dir)
