"""Figures and animations: files written, content drawn from the data, image regression."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import matplotlib as mpl
import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.testing.compare import compare_images
from PIL import Image

import encircle
from encircle import plotting
from encircle.results import Result

BASELINE = Path(__file__).parent / "baseline" / "trajectories_small.png"
#: RMS tolerance (0-255 grey levels) of the image comparison.
TOLERANCE = 3.0

# Fixed poses and no noise: the baseline run is deterministic whatever the seed.
POSES = [[-2.0, -1.0, 0.3], [-1.5, 1.2, -0.5], [-3.0, 0.2, 1.0], [-0.5, -2.0, 2.0]]


def small_scenario(**updates: object) -> encircle.Scenario:
    base = encircle.load_scenario(
        {
            "name": "figure-test",
            "duration": 12.0,
            "dt": 0.05,
            "vehicles": {"count": 4, "offset": [0.2, 0.0], "gain": 1.0, "initial_poses": POSES},
            "formation": {"radius": 1.5},
            "target": {"motion": "line", "speed": 0.1},
            "filter": {"enabled": True, "gain": 5.0},
            "sensor": {"covariance": 0.004, "period": 0.2},
        }
    )
    return base.replace(**updates) if updates else base


@pytest.fixture(scope="module")
def noisy_run() -> Result:
    return encircle.simulate(small_scenario(), seed=3)


@pytest.fixture
def default_rc():
    """Matplotlib defaults, whatever the machine's matplotlibrc says."""
    with mpl.rc_context():
        mpl.rcdefaults()
        yield


def _png_ok(path: Path, min_bytes: int = 10_000) -> np.ndarray:
    assert path.is_file(), path
    assert path.stat().st_size > min_bytes, f"{path} is only {path.stat().st_size} bytes"
    pixels = np.asarray(Image.open(path).convert("L"), dtype=float)
    assert pixels.std() > 5.0, f"{path} looks blank"
    return pixels


# ------------------------------------------------------------------- plot_result
def test_plot_result_writes_every_figure(noisy_run: Result, tmp_path: Path) -> None:
    paths = plotting.plot_result(noisy_run, tmp_path / "figs", dpi=80)
    names = [p.name for p in paths]
    assert names == list(plotting.FIGURE_FILES.values())
    for path in paths:
        _png_ok(path)
    # every figure gets its own content
    sizes = {p.stat().st_size for p in paths}
    assert len(sizes) == len(paths)


def test_filter_off_skips_the_filter_figure(tmp_path: Path) -> None:
    result = encircle.simulate(small_scenario(**{"filter.enabled": False, "duration": 3.0}))
    paths = plotting.plot_result(result, tmp_path, dpi=60)
    assert "filter.png" not in [p.name for p in paths]
    assert not (tmp_path / "filter.png").exists()
    assert len(paths) == len(plotting.FIGURE_FILES) - 1
    with pytest.raises(ValueError, match=r"filter\.enabled"):
        plotting.filter_figure(result)


def test_partial_result_is_drawn_and_labelled(noisy_run: Result, tmp_path: Path) -> None:
    k = 40
    data = {
        name: (arr[:, :k] if arr.ndim == 3 else arr[:k]) for name, arr in noisy_run.data.items()
    }
    partial = Result(
        noisy_run.scenario,
        noisy_run.seed,
        0,
        noisy_run.time[:k],
        data,
        complete=False,
        message="stopped",
    )
    paths = plotting.plot_result(partial, tmp_path, dpi=60)
    assert len(paths) == len(plotting.FIGURE_FILES)
    title = plotting.trajectory_figure(partial).axes[0].get_title()
    assert "partial" in title
    assert f"{noisy_run.time[k - 1]:.4g} s" in title


def test_trajectory_figure_draws_the_data(noisy_run: Result) -> None:
    fig = plotting.trajectory_figure(noisy_run)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "x [m]"
    assert ax.get_ylabel() == "y [m]"
    assert ax.get_aspect() == 1.0
    d = noisy_run.data
    starts = [ln for ln in ax.get_lines() if ln.get_marker() == "x"]
    ends = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    assert len(starts) == len(ends) == 4
    for i, (s, e) in enumerate(zip(starts, ends, strict=True)):
        np.testing.assert_allclose(s.get_xydata()[0], [d["x_vv"][0, 0, i], d["y_vv"][0, 0, i]])
        np.testing.assert_allclose(e.get_xydata()[0], [d["x_vv"][0, -1, i], d["y_vv"][0, -1, i]])
    circle = next(p for p in ax.patches if hasattr(p, "get_radius"))
    assert circle.get_radius() == pytest.approx(1.5)
    np.testing.assert_allclose(circle.center, [d["x_vobj"][-1], d["y_vobj"][-1]])
    assert ax.get_legend() is not None


def test_relative_figure_tends_to_the_virtual_target_offset(noisy_run: Result) -> None:
    fig = plotting.relative_figure(noisy_run)
    top = fig.axes[0]
    assert "[m]" in top.get_ylabel()
    assert "[rad]" in fig.axes[2].get_ylabel()
    assert fig.axes[2].get_xlabel() == "time t [s]"
    # r_hat_i - r_obj ends near r_vobj - r_obj = alpha along the heading (0.2 m in x)
    finals = [ln.get_ydata()[-1] for ln in top.get_lines() if ln.get_label().startswith("vehicle")]
    np.testing.assert_allclose(finals, 0.2, atol=0.1)


def test_leader_figures_show_only_leaders(noisy_run: Result) -> None:
    leaders = noisy_run.scenario.network.leaders
    for make in (plotting.measurement_figure, plotting.filter_figure):
        labels = [ln.get_label() for ln in make(noisy_run).axes[0].get_lines()]
        assert labels == [f"leader {i}" for i in leaders] + ["true $x_{obj}$"]


def test_error_figure_band_over_trials() -> None:
    result = encircle.simulate(small_scenario(duration=2.0), trials=2, seed=1)
    fig = plotting.error_figure(result)
    assert len(fig.axes) == 3
    assert any(isinstance(c, PolyCollection) for c in fig.axes[0].collections)
    single = plotting.error_figure(encircle.simulate(small_scenario(duration=2.0)))
    assert not single.axes[0].collections
    with pytest.raises(ValueError, match="trial"):
        plotting.error_figure(result, trial=2)


# ----------------------------------------------------------- image regression
def _baseline_figure(**updates: object) -> Figure:
    sc = small_scenario(**{"filter.enabled": False, "sensor.covariance": 0.0, **updates})
    result = encircle.simulate(sc, seed=0)
    return plotting.trajectory_figure(result, figsize=(4.8, 3.6), dpi=80)


def _render(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=80, metadata={"Software": None})
    return path


def test_trajectory_matches_baseline(tmp_path: Path, default_rc: None) -> None:
    actual = _render(_baseline_figure(), tmp_path / "trajectories_small.png")
    if os.environ.get("ENCIRCLE_UPDATE_BASELINE"):
        BASELINE.parent.mkdir(exist_ok=True)
        shutil.copyfile(actual, BASELINE)
        pytest.skip("baseline regenerated; rerun without ENCIRCLE_UPDATE_BASELINE")
    diff = compare_images(str(BASELINE), str(actual), tol=TOLERANCE, in_decorator=True)
    assert diff is None, f"RMS {diff['rms']:.2f} > {TOLERANCE}; see {diff['diff']}"


@pytest.mark.parametrize(
    "updates",
    [{"formation.radius": 1.3}, {"target.speed": 0.12}],
    ids=["radius", "target-speed"],
)
def test_a_misdrawn_trajectory_fails_the_comparison(
    tmp_path: Path, default_rc: None, updates: dict[str, object]
) -> None:
    actual = _render(_baseline_figure(**updates), tmp_path / "perturbed.png")
    diff = compare_images(str(BASELINE), str(actual), tol=TOLERANCE, in_decorator=True)
    assert diff is not None and diff["rms"] > TOLERANCE


# -------------------------------------------------------------------- animation
def test_animate_writes_gif_and_mp4(tmp_path: Path) -> None:
    result = encircle.simulate(small_scenario(duration=2.0))
    paths = plotting.animate(result, tmp_path / "anim", fps=5, max_frames=4, dpi=40)
    assert [p.name for p in paths] == ["animation.gif", "animation.mp4"]
    gif, mp4 = paths
    assert gif.stat().st_size > 1000 and mp4.stat().st_size > 1000
    with Image.open(gif) as im:
        assert im.n_frames == 4
        assert im.size == (256, 192)
    assert mp4.read_bytes()[4:8] == b"ftyp"


def test_animate_rejects_bad_arguments(noisy_run: Result, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="fps"):
        plotting.animate(noisy_run, tmp_path, fps=0)
    with pytest.raises(ValueError, match="max_frames"):
        plotting.animate(noisy_run, tmp_path, max_frames=0)
    with pytest.raises(ValueError, match="formats"):
        plotting.animate(noisy_run, tmp_path, formats=("avi",))


def test_frame_indices_are_bounded_and_span_the_run() -> None:
    idx = plotting.frame_indices(1001, 200)
    assert idx.size <= 200 and idx[0] == 0 and idx[-1] == 1000
    assert np.all(np.diff(idx) > 0)
    assert plotting.frame_indices(3, 200).tolist() == [0, 1, 2]


def test_package_exports_the_plotting_functions() -> None:
    # That ``import encircle`` does not load this module is tests/test_package.py's.
    assert encircle.plot_result is plotting.plot_result
    assert encircle.animate is plotting.animate


def test_metrics_only_result_has_no_figures(tmp_path: Path) -> None:
    result = encircle.simulate(small_scenario(duration=1.0), trials=2, record="metrics")
    with pytest.raises(encircle.NotRecordedError, match=r"^figures: this result kept only metrics"):
        plotting.plot_result(result, tmp_path)
    with pytest.raises(encircle.NotRecordedError, match=r"^figures: "):
        plotting.animate(result, tmp_path)
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------- the graphs (Fig. 4)
def _edge_patches(fig: Figure) -> list[list[str]]:
    """Per panel, the arrow style of every edge drawn."""
    from matplotlib.patches import FancyArrowPatch

    return [
        sorted(
            type(p.get_arrowstyle()).__name__ for p in ax.patches if isinstance(p, FancyArrowPatch)
        )
        for ax in fig.axes
    ]


def test_graph_figure_draws_one_line_per_edge(tmp_path: Path) -> None:
    ring = encircle.load_scenario("paper-sim-case1").network
    path = encircle.load_scenario("paper-experiment").network
    directed = encircle.Graph.from_edges(3, [["target", 1], [1, 2], [2, 3]])
    fig = plotting.graph_figure([("a", ring), ("b", path), ("c", directed)])
    # Target edges and one-way edges are arrows ("-|>"), opposite pairs one plain line ("-").
    arrow, line = "CurveFilledB", "Curve"
    assert _edge_patches(fig) == [
        [line] * 6 + [arrow] * 2,
        [line] * 2 + [arrow] * 3,
        [arrow] * 3,
    ]
    assert [ax.get_title() for ax in fig.axes] == ["a", "b", "c"]
    # One labelled disc per vehicle and the target's "T".
    labels = [sorted(t.get_text() for t in ax.texts) for ax in fig.axes]
    assert labels[0] == ["1", "2", "3", "4", "5", "6", "T"]
    _png_ok(plotting.save_figure(fig, tmp_path / "graphs.png"))
    with pytest.raises(ValueError, match=r"^graphs: got none"):
        plotting.graph_figure([])
