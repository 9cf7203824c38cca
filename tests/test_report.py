"""The reproduction report: end to end at a coarse step, verdicts computed from metrics."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

import encircle
from encircle import report
from encircle.cli import app
from encircle.results import Result


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    """`encircle reproduce --duration 30 --dt 0.05`, once for the module."""
    out = tmp_path_factory.mktemp("reproduce")
    res = CliRunner().invoke(
        app, ["reproduce", "--out", str(out), "--duration", "30", "--dt", "0.05"]
    )
    assert res.exit_code == 0, res.output
    return out / "report.md", res.stderr.splitlines()


def _table_rows(markdown: str) -> list[list[str]]:
    """Rows of the objectives table (the one with a 'verdict' column)."""
    block = markdown.split("## Control objectives", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in block.splitlines() if ln.startswith("| ") and "---" not in ln]
    return [[c.strip() for c in re.split(r"(?<!\\)\|", ln)[1:-1]] for ln in rows[1:]]


def test_reproduce_writes_every_file(reproduced: tuple[Path, list[str]]) -> None:
    md, messages = reproduced
    out = md.parent
    assert md == out / "report.md"
    for name in report.PRESETS:
        figures = out / name / "figures"
        assert (figures / "trajectories.png").stat().st_size > 10_000
        assert (figures / "errors.png").stat().st_size > 10_000
        assert (out / name / "metrics.json").is_file()
        assert any(m.startswith(name) for m in messages)
    page = (out / "report.html").read_text(encoding="utf-8")
    # self-contained: every figure inline, no reference to the files next to it
    per_run = 5 * len(report.PRESETS)  # trajectories, relative, measurements, filter, errors
    assert page.count('src="data:image/png;base64,') == per_run + len(report.PAPER_FIGURES)
    assert 'src="paper-' not in page
    assert "<table>" in page and "verdict" in page


def test_table_has_a_row_per_objective_and_preset(reproduced: tuple[Path, list[str]]) -> None:
    md, _ = reproduced
    rows = _table_rows(md.read_text(encoding="utf-8"))
    assert [(r[0], r[1]) for r in rows] == [
        (p, o)
        for p in report.PRESETS
        for o in ("C1 radius", "C2 spacing", "C3 heading", "filter error")
    ]
    for row in rows:
        assert len(row) == 6
        assert row[5].split(" ")[0] in {"met", "not", "n/a"}


def test_verdicts_follow_the_measured_metrics(reproduced: tuple[Path, list[str]]) -> None:
    md, _ = reproduced
    payload: dict[str, Any] = json.loads((md.parent / "report.json").read_text())
    rows = _table_rows(md.read_text(encoding="utf-8"))
    keys = {
        "C1 radius": "final_max_abs_err_radius",
        "C2 spacing": "final_max_abs_err_spacing",
        "C3 heading": "final_max_abs_err_heading",
        "filter error": "filter_rmse",
    }
    seen = 0
    for run in payload["runs"]:
        sc = encircle.load_scenario(run["preset"])
        xi, n = sc.formation.radius, sc.vehicles.count
        expected_threshold = {
            "C1 radius": report.RADIUS_TOL * xi,
            "C2 spacing": report.SPACING_TOL * 2 * math.pi / n,
            "C3 heading": report.HEADING_TOL,
        }
        for v in run["verdicts"]:
            value = run["metrics"][keys[v["objective"]]]
            assert v["value"] == pytest.approx(value)
            if v["objective"] in expected_threshold:
                assert v["threshold"] == pytest.approx(expected_threshold[v["objective"]])
            assert v["met"] == (value < v["threshold"])
            row = next(r for r in rows if r[0] == run["preset"] and r[1] == v["objective"])
            assert row[5].startswith("met" if v["met"] else "not met")
            if sc.formation.kind == "speed-adaptive" and v["objective"] == "C2 spacing":
                assert v["met"] or "expected" in v["verdict"]
            seen += 1
    assert seen == 4 * len(report.PRESETS)


def test_case1_and_experiment_enclose_the_target(reproduced: tuple[Path, list[str]]) -> None:
    """The paper's claim C1 holds for the fixed-circle runs at the coarse step."""
    payload = json.loads((reproduced[0].parent / "report.json").read_text())
    for run in payload["runs"]:
        if run["preset"] in ("paper-sim-case1", "paper-experiment"):
            c1 = next(v for v in run["verdicts"] if v["objective"] == "C1 radius")
            assert c1["met"], c1


def test_analysis_section(reproduced: tuple[Path, list[str]]) -> None:
    payload = json.loads((reproduced[0].parent / "report.json").read_text())
    experiment = next(r for r in payload["runs"] if r["preset"] == "paper-experiment")
    analysis = experiment["analysis"]
    # NOTES section 3: k = 0.3, path of three leaders, T_s = 0.2 s -> spectral radius 0.94
    rho = float(analysis["sampled controller ρ at T_s = 0.2 s"].split()[0])
    assert rho == pytest.approx(0.94, abs=0.005)
    eps = float(analysis["ε bound (38)"].split()[0])
    assert eps == pytest.approx(0.04 * math.sqrt(3) / 2.2679, rel=1e-3)
    case1 = next(r for r in payload["runs"] if r["preset"] == "paper-sim-case1")
    # NOTES section 5: two leaders, k_c = 5, nu = 0.06 -> epsilon = 0.0085 m
    assert float(case1["analysis"]["ε bound (38)"].split()[0]) == pytest.approx(0.0085, abs=1e-4)


# ------------------------------------------------------------------ the paper's figures
def _figures(md: Path) -> list[dict[str, Any]]:
    figures: list[dict[str, Any]] = json.loads((md.parent / "report.json").read_text())["figures"]
    return figures


def test_every_paper_figure_is_written_and_linked_in_order(
    reproduced: tuple[Path, list[str]],
) -> None:
    md, _ = reproduced
    out = md.parent
    assert list(report.PAPER_FIGURES) == [f"Fig. {n}" for n in (4, 6, 7, 8, 9, 10, 11)]
    for figure, file in report.PAPER_FIGURES.items():
        assert file.startswith(f"fig{int(figure.split()[1]):02d}-") and file.endswith(".png")
        assert (out / file).stat().st_size > 10_000, file
    figures = _figures(md)
    assert [(f["figure"], f["file"]) for f in figures] == list(report.PAPER_FIGURES.items())
    text = md.read_text(encoding="utf-8")
    links = re.findall(r"^- \[(Fig\. \d+)\]\((fig\d\d-[a-z0-9-]+\.png)\)$", text, re.M)
    assert links == list(report.PAPER_FIGURES.items())
    headings = re.findall(r"^### (Fig\. \d+): `(.+)`$", text, re.M)
    assert headings == links
    assert text.index("## The paper's figures") < text.index("## paper-sim-case1")


def test_each_figure_comes_from_the_papers_setting(reproduced: tuple[Path, list[str]]) -> None:
    figures = {f["figure"]: f for f in _figures(reproduced[0])}
    assert figures["Fig. 4"]["runs"] == ["paper-sim-case1", "paper-experiment"]
    assert figures["Fig. 6"]["runs"] == ["paper-sim-case1"]
    assert figures["Fig. 7"]["runs"] == ["paper-sim-case2", "paper-sim-case2-hold"]
    for n in (8, 9, 10):
        assert figures[f"Fig. {n}"]["runs"] == ["paper-experiment"]
    # Fig. 11: the experiment (3 leaders, k_c = 1, W = 0.0024 I), not Case 1.
    assert figures["Fig. 11"]["runs"][0] == "paper-experiment"
    sc = encircle.load_scenario(figures["Fig. 11"]["runs"][0])
    assert sc.network.leaders == (1, 2, 3) and sc.filter.gain == 1.0
    assert sc.sensor.covariance == 0.0024


def _expected(out: Path, number: dict[str, Any]) -> float | None:
    """The number recomputed from the saved run it names."""
    if number["source"] == "computed":
        value = report.COMPUTED[number["key"]](encircle.load_result(out / number["run"]))
        if number["index"] is not None:
            value = value[number["index"]]
        return None if value is None else float(value)
    doc = json.loads((out / number["run"] / "metrics.json").read_text())
    table = doc["metrics"] if number["source"] == "metrics" else doc["analysis"]
    value = table[number["key"]]
    return None if value is None else float(value)


def test_caption_numbers_are_the_metrics_of_the_runs_they_name(
    reproduced: tuple[Path, list[str]],
) -> None:
    md, _ = reproduced
    out = md.parent
    text = md.read_text(encoding="utf-8")
    checked = 0
    for fig in _figures(md):
        section = text.split(f"### {fig['figure']}: ", 1)[1].split("\n### ", 1)[0]
        section = section.split("\n## ", 1)[0]
        assert fig["numbers"], fig["figure"]
        for number in fig["numbers"]:
            assert number["run"] in report.PRESETS
            expected = _expected(out, number)
            if expected is None or not math.isfinite(expected):
                assert number["value"] is None or not math.isfinite(number["value"])
                continue
            assert number["value"] == pytest.approx(expected, rel=1e-12, abs=1e-15)
            shown = report.FigureNumber(**number).text()
            assert shown.startswith(f"{expected:.4g}")
            assert f"| {shown} | `{number['run']}`" in section, (fig["figure"], number)
            checked += 1
    assert checked >= 40


def test_case1_leader_estimates_coincide_and_the_experiments_do_not(
    reproduced: tuple[Path, list[str]],
) -> None:
    """Why leader 1 is invisible in the Case 1 filter plot: J_1 = J_2, so x^c_1 = x^c_2."""
    out = reproduced[0].parent
    case1 = encircle.load_result(out / "paper-sim-case1")
    experiment = encircle.load_result(out / "paper-experiment")
    assert report.leader_estimate_spread(case1) < 1e-12
    assert report.leader_estimate_spread(experiment) > 1e-3


def test_fig9_lag_is_the_filters_and_inside_epsilon(reproduced: tuple[Path, list[str]]) -> None:
    out = reproduced[0].parent
    result = encircle.load_result(out / "paper-experiment")
    offset = report.along_track_offset(result)
    predicted = report.predicted_lag(result)
    eps = encircle.analyze(result.scenario).epsilon_bound
    assert np.all(predicted < 0) and np.all(np.abs(predicted) < eps)
    assert np.all(offset < 0) and np.all(np.abs(offset) < eps)
    np.testing.assert_allclose(offset, predicted, atol=0.01)


def test_predicted_lag_on_a_path_of_three_leaders() -> None:
    """(k_c F)^-1 1 v on the path 1-2-3: F 1-row sums give (6, 5, 6)/13; then M^-1 of them."""
    sc = encircle.load_scenario("paper-experiment")
    result = encircle.simulate(sc.replace(duration=0.4))
    v = 0.04
    lag = np.array([6.0, 5.0, 6.0]) / 13.0 * v  # F = [[3,-1,0],[-1,5,-1],[0,-1,3]], k_c = 1
    m = np.array([[2.0, -1.0, 0.0], [-1.0, 3.0, -1.0], [0.0, -1.0, 2.0]])
    np.testing.assert_allclose(report.predicted_lag(result), -np.linalg.solve(m, lag))


def test_final_bearings_unwrap_along_the_vehicles() -> None:
    sc = encircle.load_scenario("paper-sim-case2").replace(duration=0.5, dt=0.05)
    result = encircle.simulate(sc)
    bearings = report.final_bearings(result)
    assert bearings.shape == (6,)
    assert np.all(np.abs(np.diff(bearings)) < 180.0)
    np.testing.assert_allclose(
        report.compressed_angles(result), np.degrees(sc.angles) * np.exp(-10.0 * 0.0012 * 0.5)
    )


def test_bad_duration_is_one_line(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path), "--duration", "-1"])
    assert res.exit_code == 2
    assert res.stderr.strip() == "error: --duration: got -1.0, expected a duration > 0 s"
    res = CliRunner().invoke(
        app, ["reproduce", "--out", str(tmp_path), "--duration", "0.01", "--dt", "0.05"]
    )
    assert res.exit_code == 2
    assert res.stderr.strip().startswith("error: dt: got 0.05 s, expected at most duration")
    assert not (tmp_path / "report.md").exists()


# ------------------------------------------------------------------ verdict logic
def _small(**updates: object) -> encircle.Scenario:
    sc = encircle.load_scenario({"duration": 20.0, "dt": 0.05, "filter": {"enabled": True}})
    return sc.replace(**updates) if updates else sc


def test_an_unsettled_run_is_not_met() -> None:
    rows = report.objective_verdicts(encircle.simulate(_small(duration=1.0)))
    c1 = rows[0]
    assert c1.objective == "C1 radius"
    assert c1.met is False and c1.verdict.startswith("not met")
    assert c1.value is not None and c1.value >= c1.threshold


def test_a_settled_run_is_met() -> None:
    rows = report.objective_verdicts(encircle.simulate(_small()))
    assert [r.met for r in rows[:3]] == [True, True, True]


def test_filter_off_gives_na() -> None:
    rows = report.objective_verdicts(encircle.simulate(_small(**{"filter.enabled": False})))
    assert rows[3].verdict == "n/a" and rows[3].met is None


def test_partial_run_is_flagged() -> None:
    full = encircle.simulate(_small(duration=4.0))
    k = 30
    data = {n: (a[:, :k] if a.ndim == 3 else a[:k]) for n, a in full.data.items()}
    partial = Result(full.scenario, 0, 0, full.time[:k], data, complete=False, message="x")
    assert all("run stopped" in r.verdict for r in report.objective_verdicts(partial)[:3])


def test_dt_must_divide_the_periods(tmp_path: Path) -> None:
    with pytest.raises(encircle.ScenarioError, match=r"^dt: got 0\.03 s.*sensor\.period"):
        report.reproduce(tmp_path, dt=0.03)
    assert not (tmp_path / "report.md").exists()


# ------------------------------------------------------------------ analysis rows
def test_analysis_rows_format_the_given_analysis(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = encircle.load_scenario("paper-experiment")
    a = encircle.analyze(sc)
    monkeypatch.setattr(report, "analyze", lambda _sc: pytest.fail("analysed again"))
    rows = dict(report.analysis_rows(sc, a, noise_free=False))
    assert rows["leaders"] == ", ".join(map(str, a.leaders))
    assert rows["ε bound (38)"].startswith(f"{a.epsilon_bound:.4g} m (ν = {a.target_max_speed:.4g}")
    lo, hi = a.gershgorin_interval
    assert rows["Gershgorin interval (37)"] == f"[{lo:.4g}, {hi:.4g}] (contains)"
    assert (
        rows["sampled controller ρ at T_s = 0.2 s"] == f"{a.sampled_spectral_radius:.4g} (stable)"
    )
    assert a.max_stable_sample_period is not None
    assert rows["largest stable T_s"].startswith(f"{a.max_stable_sample_period:.4g} s")
    assert rows["sampled filter ρ(I − T_s k_c F) at 0.2 s"].startswith(
        f"{a.filter_euler_spectral_radius:.4g} (stable below {a.filter_euler_max_period:.4g} s)"
    )


def test_reproduce_analyses_each_preset_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import encircle.analysis
    import encircle.control

    calls: list[str] = []
    scan = encircle.control.max_stable_sample_period

    def counted(*args: Any, **kwargs: Any) -> float | None:
        calls.append("scan")
        return scan(*args, **kwargs)

    for module in (encircle.analysis, encircle.control):
        monkeypatch.setattr(module, "max_stable_sample_period", counted)
    report.reproduce(tmp_path, duration=2.0, presets=("paper-experiment",))
    # One Analysis feeds metrics.json, the analysis rows and the analysis text.
    assert calls == ["scan"]
    doc = json.loads((tmp_path / "paper-experiment" / "metrics.json").read_text())
    assert doc["analysis"]["max_stable_sample_period"] is not None
