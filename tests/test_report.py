"""The reproduction report: end to end at a coarse step, verdicts computed from metrics."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import pytest

import encircle
from encircle import report
from encircle.results import Result


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    out = tmp_path_factory.mktemp("reproduce")
    messages: list[str] = []
    md = report.reproduce(out, dt=0.05, duration=30.0, progress=messages.append)
    return md, messages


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
    assert page.count('src="data:image/png;base64,') == 15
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
    assert seen == 12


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
