"""The ``encircle`` command end to end: files, overrides, checks, exit codes.

Most tests drive the typer app in-process (``CliRunner``, fast); a few run
``python -m encircle.cli`` in a subprocess to check the real entry point,
exit codes and the absence of tracebacks.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

import encircle
from encircle.cli import _ProgressBar, app
from encircle.scenario import dumps_toml

SRC = Path(encircle.__file__).resolve().parent.parent

#: A small scenario: 3 vehicles, 2 s, filter on, noisy sensor.
SMALL: dict[str, Any] = {
    "name": "small",
    "duration": 2.0,
    "dt": 0.05,
    "vehicles": {"count": 3, "initial_region": {"x": [-2.0, 0.0], "y": [-1.0, 1.0]}},
    "formation": {"radius": 1.0},
    "filter": {"enabled": True, "gain": 2.0},
    "sensor": {"covariance": 0.01, "period": 0.1},
}

#: Exact-mode RK4 with k_i dt = 4 > 2.79 (outside RK4's stability interval): diverges.
DIVERGING = ["--set", "vehicles.gain=40.0", "--set", "dt=0.1", "--set", "duration=10"]


def write(path: Path, data: dict[str, Any]) -> Path:
    path.write_text(dumps_toml(data), encoding="utf-8")
    return path


@pytest.fixture
def small(tmp_path: Path) -> Path:
    return write(tmp_path / "small.toml", SMALL)


def invoke(*args: str | Path) -> Any:
    return CliRunner().invoke(app, [str(a) for a in args])


def run_module(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
    }
    return subprocess.run(
        [sys.executable, "-m", "encircle.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=120,
    )


# ------------------------------------------------------------------ run
def test_run_writes_files_that_read_back_equal(small: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = invoke("run", small, "--out", out, "--trials", "2", "--seed", "5", "--no-plots")
    res2 = invoke("run", small, "--out", tmp_path / "o2", "--seed", "5", "--csv", "--mat", "-q")
    assert res.exit_code == 0, res.output
    assert res2.exit_code == 0, res2.output
    for name in ("result.nc", "metrics.json", "scenario.toml"):
        assert (out / name).is_file()

    expected = encircle.simulate(encircle.load_scenario(SMALL).replace(seed=5), trials=2)
    loaded = encircle.load_result(out)
    assert loaded.trials == 2 and loaded.seed == 5 and loaded.complete
    np.testing.assert_array_equal(loaded.time, expected.time)
    for name, arr in expected.data.items():
        np.testing.assert_array_equal(loaded.data[name], arr, err_msg=name)
    assert loaded.metrics == expected.metrics

    doc = json.loads((out / "metrics.json").read_text())
    assert doc["metrics"] == expected.metrics
    assert doc["trials"] == 2 and doc["seed"] == 5
    resolved = encircle.load_scenario(out / "scenario.toml")
    assert resolved.to_dict() == expected.scenario.to_dict()
    # The table shows the measured C1 value.
    c1 = expected.metrics["final_max_abs_err_radius"]
    assert c1 is not None and f"{c1:.4g}" in res.stdout
    assert "C2" in res.stdout and "C3" in res.stdout

    # --csv / --mat hold the same numbers; -q prints nothing.
    assert res2.stdout == ""
    single = encircle.simulate(encircle.load_scenario(SMALL).replace(seed=5))
    import pandas as pd
    from scipy.io import loadmat

    frame = pd.read_csv(tmp_path / "o2" / "result.csv")
    assert len(frame) == single.time.size * 3
    np.testing.assert_array_equal(frame["x"].to_numpy().reshape(-1, 3), single["x"][0])
    mat = loadmat(tmp_path / "o2" / "result.mat")
    np.testing.assert_array_equal(mat["theta"].reshape(single["theta"].shape), single["theta"])


def test_set_overrides_reach_the_run(small: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    res = invoke(
        "run",
        small,
        "-o",
        out,
        "--no-plots",
        "-q",
        "--set",
        "filter.gain=2.5",
        "--set",
        "vehicles.offset[0]=0.3",
        "--set",
        "name=tuned",
    )
    assert res.exit_code == 0, res.output
    stored = tomllib.loads((out / "scenario.toml").read_text())
    assert stored["filter"]["gain"] == 2.5
    assert stored["vehicles"]["offset"] == [0.3, 0.0]
    assert stored["name"] == "tuned"
    loaded = encircle.load_result(out)
    # The recorded virtual point sits alpha = 0.3 ahead of the vehicle along its heading.
    dx = loaded["x_vv"] - loaded["x"]
    np.testing.assert_allclose(dx, 0.3 * np.cos(loaded["theta"]), atol=1e-12)


def test_run_defaults_to_case1_and_runs_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    res = invoke("run", "--set", "duration=0.5", "--no-plots", "-q")
    assert res.exit_code == 0, res.output
    stored = encircle.load_scenario(tmp_path / "runs" / "paper-sim-case1" / "scenario.toml")
    preset = encircle.load_scenario("paper-sim-case1")
    assert stored.to_dict() == preset.replace(duration=0.5).to_dict()


def test_numerical_failure_exits_3_and_keeps_partial(tmp_path: Path) -> None:
    out = tmp_path / "nf"
    res = invoke("run", "paper-sim-case1", "-o", out, "--no-plots", *DIVERGING)
    assert res.exit_code == 3, res.output
    # One line: when, which vehicle, and where the partial result is. (A run slow enough
    # for the progress bar leaves a blank line when stderr is not a terminal.)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert re.match(
        r"error: numerical failure at t = [0-9.e+-]+ s: vehicle \d+ \(trial 0\) .*; the "
        r"partial result \(0\.\.[0-9.e+-]+ s\) is saved in '.*nf'$",
        lines[0],
    ), lines[0]
    partial = encircle.load_result(out)
    assert not partial.complete
    assert 0.0 < partial.time[-1] < 10.0
    assert np.isfinite(partial["x"]).all()
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["complete"] is False and "numerical failure" in doc["message"]


def test_a_failure_with_an_infinite_metric_keeps_its_partial_result(tmp_path: Path) -> None:
    out = tmp_path / "inf"
    args = ["--set", "filter.gain=1e6", "--set", "vehicles.v_max=1.0", "--set", "duration=2"]
    res = invoke("run", "paper-sim-case1", "-o", out, "--no-plots", *args)
    assert res.exit_code == 3, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "is saved in" in lines[0], res.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["complete"] is False
    # JSON has no infinity: the metric is null, and named as infinite.
    assert doc["non_finite"] == {"filter_rmse": "inf"}
    assert doc["metrics"]["filter_rmse"] is None
    assert math.isinf(encircle.load_result(out).metrics["filter_rmse"])


# ------------------------------------------------------------------ other commands
def test_presets_lists_every_preset() -> None:
    res = invoke("presets")
    assert res.exit_code == 0
    for name in ("paper-sim-case1", "paper-sim-case2", "paper-experiment"):
        assert name in res.stdout


def test_version() -> None:
    res = invoke("--version")
    assert res.exit_code == 0 and res.stdout.strip() == f"encircle {encircle.__version__}"


def test_check_json_parses(small: Path) -> None:
    res = invoke("check", small, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["valid"] is True
    assert doc["summary"]["leaders"] == [1, 2]
    assert doc["summary"]["followers"] == [3]
    assert doc["scenario"] == encircle.load_scenario(SMALL).to_dict()
    assert "analysis" in doc


def test_check_sampled_reports_stability_margin() -> None:
    res = invoke("check", "paper-experiment", "--json")
    doc = json.loads(res.stdout)
    from encircle.control import sampled_spectral_radius

    sc = encircle.load_scenario("paper-experiment")
    rho = sampled_spectral_radius(sc.network, sc.vehicles.gains, 0.2)
    assert doc["summary"]["sampled_spectral_radius"] == pytest.approx(rho)
    assert rho < 1.0
    text = invoke("check", "paper-experiment")
    assert text.exit_code == 0 and "sampled_spectral_radius" in text.stdout


def test_check_reports_the_safety_feasibility_of_the_circle() -> None:
    # Filter off, an obstacle on the circle: valid, and the report says what enabling meets.
    crossing = ["--set", "obstacles=[{center = [1.0, 2.0], radius = 0.3}]"]
    res = invoke("check", "paper-sim-case1", "--json", *crossing)
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)["analysis"]["safety"]
    sc = encircle.load_scenario("paper-sim-case1")
    n, xi = sc.vehicles.count, sc.formation.radius
    assert rep["enabled"] is False and rep["feasible"] is False and rep["form"] == "continuous"
    assert rep["neighbour_spacing"] == pytest.approx(2 * xi * math.sin(math.pi / n))
    assert rep["distance"] == sc.safety_limits.distance
    assert [c["obstacle"] for c in rep["obstacles"]] == [0] and rep["obstacles"][0]["gap_m"] < 0
    text = invoke("check", "paper-sim-case1", *crossing)
    assert text.exit_code == 0, text.output
    assert "formation circle INFEASIBLE" in text.stdout
    assert "obstacles crossing the circle: 1" in text.stdout
    assert "obstacle 0 (centre (1, 2)" in text.stdout
    # Filter on, sampled: the tightened distances, and a feasible circle.
    res = invoke("check", "paper-experiment", "--json", "--set", "safety.enabled=true")
    rep = json.loads(res.stdout)["analysis"]["safety"]
    assert rep["enabled"] is True and rep["feasible"] is True and rep["form"] == "sampled"
    assert rep["obstacles"] == [] and rep["reasons"] == []
    assert rep["distance"] > encircle.load_scenario("paper-experiment").safety_limits.distance
    text = invoke("check", "paper-experiment", "--set", "safety.enabled=true")
    assert "safety filter: on; formation circle feasible (sampled form" in text.stdout
    # The same report in the run folder's metrics.json (the analysis section).
    assert "safety" in encircle.analyze("paper-experiment").to_dict()


def test_check_computes_the_analysis_once(monkeypatch: pytest.MonkeyPatch) -> None:
    # The stability margin (a 240-point scan) is computed by the Analysis alone.
    import encircle.analysis
    import encircle.control
    import encircle.plan
    from encircle import cli

    calls: list[float] = []
    scan = encircle.control.max_stable_sample_period

    def counted(*args: Any, **kwargs: Any) -> float | None:
        calls.append(1.0)
        return scan(*args, **kwargs)

    for module in (encircle.analysis, encircle.control, encircle.plan, cli):
        monkeypatch.setattr(module, "max_stable_sample_period", counted, raising=False)
    radii: list[float] = []
    radius = encircle.control.sampled_spectral_radius

    def counted_radius(*args: Any, **kwargs: Any) -> float:
        radii.append(1.0)
        return radius(*args, **kwargs)

    for module in (encircle.analysis, encircle.plan):
        monkeypatch.setattr(module, "sampled_spectral_radius", counted_radius)
    res = invoke("check", "paper-experiment", "--json")
    assert res.exit_code == 0, res.output
    assert len(calls) == 1
    # The spectral radius at T_s: once, in the Analysis (the scan calls control's own name).
    assert len(radii) == 1
    doc = json.loads(res.stdout)
    assert (
        doc["summary"]["max_stable_sample_period_s"] == doc["analysis"]["max_stable_sample_period"]
    )
    assert doc["summary"]["sampled_spectral_radius"] == doc["analysis"]["sampled_spectral_radius"]


def test_metrics_table_reads_the_registry(small: Path, tmp_path: Path) -> None:
    from encircle.metrics import SUMMARY_METRICS

    res = invoke("run", small, "-o", tmp_path / "t", "--no-plots")
    assert res.exit_code == 0, res.output
    for m in SUMMARY_METRICS:
        assert m.label in res.stdout, m.name


def test_runtime_commands_share_the_runtime_options() -> None:
    import typer.main

    from encircle import cli

    group = typer.main.get_command(cli.app)
    names = {
        cmd: {p.name for p in group.commands[cmd].params}  # type: ignore[attr-defined]
        for cmd in ("agent", "world", "launch")
    }
    shared = {f.name for f in dataclasses.fields(cli._RuntimeOptions)}
    assert len(shared) == 22
    for cmd, params in names.items():
        assert shared <= params, cmd
    ros2 = {"ros2", "namespace", "pose_type", "target_type", "stamped", "frame", "team_frame"}
    ros2 |= {"transform", "stale"}
    assert names["agent"] - shared == {"scenario", "vehicle", "summary", *ros2}
    assert names["world"] - shared == {"scenario", "log", "summary", "rerun", "mcap", "ros2"}
    assert names["launch"] - shared == {"scenario", "out", "kill", "no_plots", "rerun", "mcap"}
    # The options a launcher passes to its children give back the same configuration.
    cfg = cli._RuntimeOptions(team="t", loss=0.2, wait=0.1, seed=4).config("tcp/127.0.0.1:0")
    ctx = group.commands["agent"].make_context(  # type: ignore[attr-defined]
        "agent", ["x", "--vehicle", "1", *cfg.to_args()]
    )
    parsed = cli._RuntimeOptions(**{k: ctx.params[k] for k in shared})
    assert parsed.config("unused") == cfg


def test_damaged_result_exits_2_naming_the_file(tmp_path: Path) -> None:
    (tmp_path / "result.nc").write_text("not netcdf")
    res = invoke("plot", tmp_path)
    _expect_one_line(res, str(tmp_path / "result.nc"))
    assert "cannot read" in res.stderr


def test_unwritable_file_exits_2_in_one_line(tmp_path: Path) -> None:
    import typer

    from encircle.cli import guarded

    def write() -> None:
        (tmp_path / "no-such-dir" / "f").write_text("x")

    with pytest.raises(typer.Exit) as info:
        guarded(write)
    assert info.value.exit_code == 2
    # An OSError that names no file is not bad input: it propagates.
    with pytest.raises(TimeoutError):
        guarded(lambda: (_ for _ in ()).throw(TimeoutError("the world did not finish")))


def test_check_refuses_an_unstable_sampled_setting_as_run_does(tmp_path: Path) -> None:
    res = invoke("check", "paper-experiment", "--set", "sample_period=2.0")
    _expect_one_line(res, "sample_period: got 2.0 s")
    assert "unstable" in res.stderr
    allowed = invoke(
        "check", "paper-experiment", "--set", "sample_period=2.0", "--set", "allow_unstable=true"
    )
    assert allowed.exit_code == 0, allowed.output
    assert "UNSTABLE" in allowed.stdout


def test_check_json_on_bad_input(tmp_path: Path) -> None:
    bad = write(tmp_path / "bad.toml", {**SMALL, "formation": {"radius": -1.0}})
    res = invoke("check", bad, "--json")
    assert res.exit_code == 2
    doc = json.loads(res.stdout)
    assert doc["valid"] is False and doc["path"] == "formation.radius"


def test_progress_hook_and_bar() -> None:
    calls: list[float] = []
    encircle.simulate({"duration": 5.0, "dt": 0.01}, progress=calls.append)
    assert 50 <= len(calls) <= 102
    assert calls == sorted(calls) and calls[0] == 0.0 and calls[-1] == 1.0
    # A quick run never shows a bar; a slow one does unless quiet.
    quick = _ProgressBar("x", quiet=False)
    for f in calls:
        quick(f)
    assert quick.bar is None
    slow = _ProgressBar("x", quiet=False)
    slow.start -= 10.0
    with slow:
        slow(0.1)
        assert slow.bar is not None
    quiet = _ProgressBar("x", quiet=True)
    quiet.start -= 10.0
    quiet(0.1)
    assert quiet.bar is None


# ------------------------------------------------------------------ bad input: exit 2
def _bad_file(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.write_text(text, encoding="utf-8")
    return path


def _with(**sections: Any) -> dict[str, Any]:
    data = json.loads(json.dumps(SMALL))
    for key, value in sections.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key].update(value)
        else:
            data[key] = value
    return data


BAD_SCENARIOS: list[tuple[str, dict[str, Any], str]] = [
    ("unknown-key", _with(vehicles={"cont": 3}), "vehicles.cont"),
    ("wrong-type-str", _with(duration="long"), "duration"),
    ("wrong-type-int", _with(vehicles={"count": 2.5}), "vehicles.count"),
    ("negative-radius", _with(formation={"radius": -1.0}), "formation.radius"),
    ("alpha-zero", _with(vehicles={"offset": [0.0, 0.1]}), "vehicles.offset[0]"),
    ("negative-gain", _with(vehicles={"gain": -1.5}), "vehicles.gain"),
    (
        "unreachable",
        _with(graph={"edges": [["target", 1], [1, 2]]}),
        "graph.edges",
    ),
    (
        "duplicate-edge",
        _with(graph={"edges": [["target", 1], [1, 2], [1, 2], [2, 3]]}),
        "graph.edges[2]",
    ),
    (
        "self-loop",
        _with(graph={"edges": [["target", 1], [1, 1], [1, 2], [2, 3]]}),
        "graph.edges[1]",
    ),
    (
        "vehicle-out-of-range",
        _with(graph={"edges": [["target", 1], [1, 2], [2, 3], [3, 7]]}),
        "graph.edges[3][1]",
    ),
    (
        "covariance-not-psd",
        _with(sensor={"covariance": [[1.0, 2.0], [2.0, 1.0]]}),
        "sensor.covariance",
    ),
    ("dt-above-duration", _with(dt=5.0), "dt"),
    (
        "sample-period-not-multiple",
        _with(mode="sampled", dt=0.02, sample_period=0.03, sensor={"period": 0.1}),
        "sample_period",
    ),
    ("sensor-period-not-multiple", _with(sensor={"period": 0.07}), "sensor.period"),
    ("unknown-motion", _with(target={"motion": "zigzag"}), "target.motion"),
    (
        "unstable-sampled",
        _with(mode="sampled", dt=0.1, sample_period=0.2, vehicles={"gain": 20.0}),
        "sample_period",
    ),
]


def _expect_one_line(res: Any, field: str) -> None:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ")
    assert field in lines[0]
    assert "Traceback" not in res.output


@pytest.mark.parametrize(
    ("data", "field"), [(d, f) for _, d, f in BAD_SCENARIOS], ids=[i for i, _, _ in BAD_SCENARIOS]
)
def test_bad_scenario_exits_2_naming_field(
    tmp_path: Path, data: dict[str, Any], field: str
) -> None:
    path = write(tmp_path / "bad.toml", data)
    _expect_one_line(invoke("run", path, "-o", tmp_path / "o", "--no-plots"), field)
    _expect_one_line(invoke("check", path), field)


def test_nan_in_file_exits_2(tmp_path: Path) -> None:
    path = _bad_file(tmp_path, "nan.toml", "duration = 2.0\ndt = nan\n")
    _expect_one_line(invoke("run", path, "-o", tmp_path / "o"), "dt")


def test_broken_toml_gives_line_and_column(tmp_path: Path) -> None:
    path = _bad_file(tmp_path, "broken.toml", "duration = 2.0\n[vehicles\ncount = 3\n")
    res = invoke("run", path, "-o", tmp_path / "o")
    _expect_one_line(res, "broken.toml")
    assert "line 2" in res.stderr and "column" in res.stderr


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["run", "paper-sim-cas1"], "did you mean 'paper-sim-case1'"),
        (["run", "missing.toml"], "missing.toml"),
        (["run", "--set", "vehicles.cont=3"], "did you mean 'count'"),
        (["run", "--set", "filter.gain"], "--set"),
        (["run", "--set", "duration=nan"], "duration"),
        (["run", "--set", "vehicles.offset[4]=1"], "vehicles.offset[4]"),
        (["run", "--trials", "0"], "--trials"),
        (["run", "--seed", "-3"], "seed"),
        (["check", "nonexistent-preset"], "scenario"),
        (["plot", "no-such-dir"], "result"),
        (["reproduce", "--dt", "-1"], "--dt"),
    ],
    ids=lambda v: v if isinstance(v, str) else "-".join(v)[:40],
)
def test_bad_arguments_exit_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], field: str
) -> None:
    monkeypatch.chdir(tmp_path)
    _expect_one_line(invoke(*args), field)


def test_unreadable_scenario_files_exit_2(tmp_path: Path) -> None:
    folder = tmp_path / "dir.toml"
    folder.mkdir()
    _expect_one_line(invoke("run", folder, "-o", tmp_path / "o"), "dir.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"duration = \xff\xfe\n")
    _expect_one_line(invoke("run", binary, "-o", tmp_path / "o"), "not UTF-8")


def test_unwritable_out_exits_2_before_running(small: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    _expect_one_line(invoke("run", small, "--out", blocker / "sub"), "--out")
    _expect_one_line(invoke("run", small, "--out", blocker), "--out")


# ------------------------------------------------------------------ real subprocesses
def test_subprocess_run_and_exit_codes(small: Path, tmp_path: Path) -> None:
    ok = run_module("run", small, "--out", tmp_path / "sp", "--no-plots", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "sp" / "result.nc").is_file()
    assert encircle.load_result(tmp_path / "sp").metrics == encircle.simulate(SMALL).metrics

    bad = run_module("run", "no-such-preset", cwd=tmp_path)
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "scenario" in bad.stderr

    nf = run_module(
        "run", "paper-sim-case1", "-o", tmp_path / "nf", "--no-plots", *DIVERGING, cwd=tmp_path
    )
    assert nf.returncode == 3, nf.stderr
    assert "Traceback" not in nf.stderr and "vehicle" in nf.stderr
    assert not encircle.load_result(tmp_path / "nf").complete


# ------------------------------------------------------------------ figures
def test_run_writes_figures(small: Path, tmp_path: Path) -> None:
    res = invoke("run", small, "-o", tmp_path / "f", "-q")
    assert res.exit_code == 0, res.output
    assert list((tmp_path / "f" / "figures").glob("*.png"))


def test_plot_command_redraws_saved_result(small: Path, tmp_path: Path) -> None:
    assert invoke("run", small, "-o", tmp_path / "p", "--no-plots", "-q").exit_code == 0
    res = invoke("plot", tmp_path / "p")
    assert res.exit_code == 0, res.output
    assert list((tmp_path / "p" / "figures").glob("*.png"))


def test_animate_writes_gif_and_mp4(small: Path, tmp_path: Path) -> None:
    res = invoke("run", small, "-o", tmp_path / "a", "--no-plots", "--animate", "-q")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "a" / "animation.gif").is_file()
    assert (tmp_path / "a" / "animation.mp4").is_file()


def test_reproduce_writes_report(tmp_path: Path) -> None:
    res = invoke("reproduce", "--out", tmp_path / "rep", "--dt", "0.05", "-q")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "rep" / "report.md").is_file()
    assert (tmp_path / "rep" / "report.html").is_file()
    for preset in ("paper-sim-case1", "paper-sim-case2", "paper-experiment"):
        assert encircle.load_result(tmp_path / "rep" / preset).complete


def test_library_warnings_are_one_line(small: Path, tmp_path: Path) -> None:
    directed = '[["target", 1], ["target", 2], [1, 2], [2, 3]]'
    res = invoke(
        "run", small, "-o", tmp_path / "w", "--no-plots", "-q", "--set", f"graph.edges={directed}"
    )
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines == [ln for ln in lines if ln.startswith("warning: graph.edges")]
    assert len(lines) == 1


# ------------------------------------------------------------------ recording modes
def test_record_metrics_keeps_metrics_only_and_reads_back(small: Path, tmp_path: Path) -> None:
    out = tmp_path / "m"
    res = invoke("run", small, "--out", out, "--trials", "3", "--record", "metrics", "-q")
    assert res.exit_code == 0, res.output
    assert not (out / "figures").exists()
    loaded = encircle.load_result(out)
    assert loaded.record == "metrics" and loaded.trials == 3
    full = encircle.simulate(encircle.load_scenario(small), trials=3)
    for name, values in full.trial_metrics.items():
        np.testing.assert_allclose(loaded.trial_metrics[name], values, rtol=1e-12)
    with pytest.raises(KeyError, match="kept only metrics"):
        loaded["x"]
    # Figures of a metrics-only result: exit 2 with one line, not a traceback.
    again = invoke("plot", out)
    assert again.exit_code == 2 and "kept only metrics" in again.output


def test_record_every_k_steps(small: Path, tmp_path: Path) -> None:
    out = tmp_path / "k"
    res = invoke("run", small, "--out", out, "--record", "4", "--no-plots", "-q")
    assert res.exit_code == 0, res.output
    loaded = encircle.load_result(out)
    full = encircle.simulate(encircle.load_scenario(small))
    np.testing.assert_array_equal(loaded.time, full.time[::4])
    np.testing.assert_array_equal(loaded["x"], full["x"][:, ::4])
    # The metrics were computed on every step, not on the kept ones.
    for name, value in full.metrics.items():
        if value is None:
            assert loaded.metrics[name] is None
        else:
            assert loaded.metrics[name] == pytest.approx(value, rel=1e-12)


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (("--record", "sometimes"), "--record: got 'sometimes'"),
        (("--record", "0"), "--record: got '0'"),
        (("--record", "metrics", "--csv"), "--record: got 'metrics' with --csv"),
    ],
)
def test_bad_record_exits_2(small: Path, tmp_path: Path, args: tuple[str, ...], text: str) -> None:
    res = invoke("run", small, "--out", tmp_path / "bad", *args)
    assert res.exit_code == 2
    assert text in res.output


# ------------------------------------------- hostile input: one line, exit 2, nothing left
def _nothing_left(folder: Path, before: set[str]) -> None:
    assert {p.name for p in folder.iterdir()} == before


def _refused(res: Any, field: str) -> None:
    """Exit 2, one ``error:`` line on stderr of at most 500 characters, no traceback."""
    _expect_one_line(res, field)
    assert len(res.stderr.strip()) <= 500


NESTED = "[" * 600 + "]" * 600

#: (id, check arguments after the scenario, text in the error line): each refused by `check`.
HOSTILE_CHECKS = [
    ("huge-duration", ["--set", "duration=1e9"], "a larger dt or a shorter duration"),
    ("tiny-dt", ["--set", "dt=1e-9"], "a larger dt"),
    ("dt-1e-300", ["--set", "dt=1e-300"], "a larger dt"),
    ("sensor-period", ["--set", "sensor.period=1e7"], "sensor.period: got 10000000.0 s"),
    ("trials-1e9", ["--trials", "1000000000"], "fewer trials"),
    ("trials-10000-full", ["--trials", "10000"], 'record = "metrics"'),
    ("nested-set", ["--set", f"vehicles.offset={NESTED}"], "nested deeper than 16"),
    ("count-beyond-64-bits", ["--set", f"vehicles.count={2**70}"], "vehicles.count"),
    ("gain-1e308", ["--set", "filter.gain=1e308"], "filter.gain"),
    ("long-string", ["--set", "mode=" + "x" * 1_000_000], "mode"),
    ("trials-abc", ["--trials", "abc"], "--trials"),
    ("dt-subnormal", ["--set", "dt=5e-324"], "dt: got 5e-324 s, expected a larger dt"),
    ("dt-1e-310", ["--set", "dt=1e-310"], "dt: got 1e-310 s"),
    ("int-5000-digits", ["--set", "seed=" + "7" * 5000], "integer of more than 4,300 digits"),
    ("int-50-digits", ["--set", "vehicles.count=" + "7" * 50], "7777777777...(50 digits)"),
    ("seed-beyond-128-bits", ["--set", f"seed={2**128}"], "seed: got"),
    ("key-named-bool", ["--set", "bool="], "unknown key 'bool' in the scenario"),
    ("key-named-float", ["--set", "filter.float=1"], "unknown key 'float' in filter"),
]


@pytest.mark.parametrize(
    ("args", "field"), [(a, f) for _, a, f in HOSTILE_CHECKS], ids=[i for i, _, _ in HOSTILE_CHECKS]
)
def test_hostile_check_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], field: str
) -> None:
    monkeypatch.setenv("ENCIRCLE_MEMORY_LIMIT", "8G")  # the same refusals on any machine
    monkeypatch.chdir(tmp_path)
    _refused(invoke("check", "paper-sim-case1", *args), field)
    _nothing_left(tmp_path, set())


def test_the_same_sizes_refused_by_run_leave_no_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ENCIRCLE_MEMORY_LIMIT", "8G")
    out = tmp_path / "new" / "run"
    _refused(invoke("run", "--out", out, "--trials", "10000"), 'record = "metrics"')
    _refused(invoke("run", "--out", out, "--set", "duration=1e9"), "a larger dt")
    _nothing_left(tmp_path, set())
    # A metrics-only Monte Carlo of the same size is allowed (it is chunked).
    res = invoke("check", "paper-sim-case1", "--trials", "10000", "--record", "metrics")
    assert res.exit_code == 0, res.output


def test_a_limit_from_the_environment_is_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ENCIRCLE_MEMORY_LIMIT", "lots")
    _refused(invoke("check", "paper-sim-case1"), "ENCIRCLE_MEMORY_LIMIT: got 'lots'")
    monkeypatch.setenv("ENCIRCLE_MEMORY_LIMIT", "1K")
    _refused(invoke("check", "paper-sim-case1"), "above the limit of")


def test_bracketed_text_is_printed_as_written(tmp_path: Path) -> None:
    res = invoke("check", "paper-sim-case1", "--set", "name=[/x]")
    assert res.exit_code == 0, res.output
    assert "[/x]: valid" in res.stdout
    _refused(invoke("check", "paper-sim-case1", "--set", "mode=[nan, 0.0]"), "got [nan, 0.0]")
    out = tmp_path / "[red]" / "[/x]"
    res = invoke("run", "--out", out, "--set", "duration=1", "--no-plots")
    assert res.exit_code == 0, res.output
    assert (out / "result.nc").is_file()
    assert f"result written to {out}" in " ".join(res.stdout.split())


def test_a_long_list_is_summarised() -> None:
    res = invoke("check", "paper-sim-case1", "--set", "vehicles.count=20000")
    _refused(res, "graph.edges")
    assert "vehicle(s) 7, 8, 9, ... 20000 (19,994 in all)" in res.stderr


def test_a_long_number_is_shortened_in_linear_time() -> None:
    from encircle.cli import one_line

    def seconds(text: str) -> float:
        t0 = time.perf_counter()
        one_line(text)
        return time.perf_counter() - t0

    # The reference: text of the same length with no digit at all.
    reference = min(seconds("got '" + "x" * 1_000_000 + "'") for _ in range(3))
    digits = "got '" + "1" * 1_000_000 + "', expected a number"
    # A quadratic pattern takes minutes here (10^12 steps); linear, a few references.
    assert min(seconds(digits) for _ in range(3)) < 50 * reference + 0.05
    line = one_line(digits)
    assert "1111111111...(1,000,000 digits)" in line and len(line) <= 500
    listed = ", ".join(["12"] * 100_000) + " and " + "9" * 500_000
    assert seconds(listed) < 50 * reference + 0.05
    assert "(100,000 in all)" in one_line(listed)


def test_a_scenario_file_with_a_huge_integer_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "huge.toml"
    path.write_text("seed = " + "3" * 5000 + "\n", encoding="utf-8")
    _refused(invoke("check", path), "integer of more than 4,300 digits")


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[[obstacles]]\ncenter = [1.0, 2.0]\nradius = 0.5\ncolour = 1\n", "center, radius"),
        ('[[events]]\ntime = 1.0\nkind = "lose"\nvehicle = 3\nwhen = 2\n', "edges, kind, pose"),
        ("[[graph.schedule]]\ntime = 1.0\nedges = [[0, 1]]\nedgs = 2\n", "'edges'? valid keys"),
    ],
    ids=["obstacles", "events", "schedule"],
)
def test_an_unknown_key_of_an_item_table_lists_its_keys(
    tmp_path: Path, text: str, field: str
) -> None:
    path = tmp_path / "item.toml"
    path.write_text(text, encoding="utf-8")
    res = invoke("check", path)
    _refused(res, field)
    assert not res.stderr.rstrip().endswith("valid keys:")


@pytest.mark.parametrize("kind", ["nested", "device"])
def test_unreadable_scenario_files(tmp_path: Path, kind: str) -> None:
    if kind == "nested":
        path = tmp_path / "nested.toml"
        path.write_text(f"x = {NESTED}\n", encoding="utf-8")
    else:
        path = Path("/dev/zero")
        if not path.exists():
            pytest.skip("no /dev/zero here")
    _refused(invoke("check", path), str(path))


def test_bit_flipped_result_is_one_line(tmp_path: Path) -> None:
    out = tmp_path / "r"
    assert invoke("run", "--out", out, "--set", "duration=1", "--no-plots", "-q").exit_code == 0
    raw = bytearray((out / "result.nc").read_bytes())
    for offset in range(len(raw) // 2, len(raw), max(1, len(raw) // 64)):
        raw[offset] ^= 0xFF
    (out / "result.nc").write_bytes(bytes(raw))
    _refused(invoke("plot", out), str(out / "result.nc"))
    assert not (out / "figures").exists()


def test_run_folders_are_never_mixed(tmp_path: Path) -> None:
    out = tmp_path / "r"
    quick = ["--set", "duration=1", "--no-plots", "-q"]
    assert invoke("run", "--out", out, *quick, "--csv").exit_code == 0
    before = (out / "result.nc").read_bytes()
    _refused(invoke("run", "--out", out, *quick), "--overwrite")
    assert (out / "result.nc").read_bytes() == before
    (out / "notes.txt").write_text("mine", encoding="utf-8")
    assert invoke("run", "--out", out, *quick, "--overwrite", "--seed", "5").exit_code == 0
    # The old run's CSV is gone, the new run is whole, the user's own file stays.
    assert {p.name for p in out.iterdir()} == {
        "result.nc",
        "metrics.json",
        "scenario.toml",
        "notes.txt",
    }
    assert encircle.load_result(out).seed == 5


def test_empty_out_and_a_failed_run_leave_nothing(tmp_path: Path, monkeypatch: Any) -> None:
    monkeypatch.chdir(tmp_path)
    _refused(invoke("run", "--out", ""), "--out: got ''")
    res = invoke(
        "run", "--out", tmp_path / "a" / "b", "--set", "mode=sampled", "--set", "sample_period=5"
    )
    _refused(res, "sample_period")
    _nothing_left(tmp_path, set())


def test_initial_poses_override_a_preset_region() -> None:
    poses = "[" + ", ".join(f"[{i}.0, 0.0, 0.0]" for i in range(6)) + "]"
    res = invoke("check", "paper-sim-case1", "--set", f"vehicles.initial_poses={poses}")
    assert res.exit_code == 0, res.output


def test_a_full_disk_is_one_line_for_run_view_and_sweep(tmp_path: Path, full_disk: Path) -> None:
    quick = ["--set", "duration=1", "--no-plots", "-q"]
    res = invoke("run", "--out", full_disk / "r", *quick)
    _refused(res, "No space left on device")
    assert "result.nc" in res.stderr and ".encircle-partial" not in res.stderr
    assert not (full_disk / "r").exists()  # nothing half-written, no empty folder
    assert invoke("run", "--out", tmp_path / "ok", *quick).exit_code == 0
    pytest.importorskip("bokeh")
    res = invoke("view", tmp_path / "ok", "--out", full_disk / "v.html")
    assert res.exit_code == 2, res.output
    # The page's note, then the error: one line, no traceback.
    assert res.stderr.strip().splitlines()[-1].startswith("error: ")
    assert res.stderr.strip().endswith("v.html: No space left on device")
    assert "Traceback" not in res.output
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        'base = "paper-sim-case1"\n[set]\nduration = 1.0\n[axes]\n"filter.gain" = [1.0]\n',
        encoding="utf-8",
    )
    res = invoke("sweep", sweep, "--out", full_disk / "s", "-w", "0", "-q", "--no-figures")
    _refused(res, "No space left on device")
    leftovers = [p.name for p in full_disk.rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []


def test_a_run_killed_while_drawing_leaves_no_run_marked_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import encircle.plotting

    out = tmp_path / "r"

    def killed(*args: Any, **kwargs: Any) -> list[Path]:
        raise KeyboardInterrupt  # as Ctrl-C (or SIGTERM) would, half-way through the figures

    monkeypatch.setattr(encircle.plotting, "plot_result", killed)
    res = invoke("run", "--out", out, "--set", "duration=1", "-q")
    assert res.exit_code != 0
    assert not (out / "result.nc").exists() and not (out / "metrics.json").exists()
    monkeypatch.undo()
    # A process killed outright leaves its staging folder (here a copy of a whole run);
    # --overwrite removes it with the run it replaces.
    quick = ["--set", "duration=1", "--no-plots", "-q"]
    assert invoke("run", "--out", out, *quick).exit_code == 0
    stale = out / ".encircle-partial-killed"
    stale.mkdir()
    for name in ("result.nc", "metrics.json"):
        (stale / name).write_bytes((out / name).read_bytes())
    _refused(invoke("run", "--out", out, *quick), "--overwrite")
    res = invoke("run", "--out", out, *quick, "--overwrite")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "result.nc", "scenario.toml"]
