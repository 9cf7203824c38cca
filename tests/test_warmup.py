"""Compiling ahead (encircle.warmup, ``encircle compile``): the short runs, the jobs, and
later runs that find every kernel they use compiled."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

import pytest
from typer.testing import CliRunner

import encircle
from encircle.cli import app
from encircle.scenario import preset_names
from encircle.warmup import compile_kernels, default_jobs, short_run

# A fresh process: the full-length runs of the compiled scenarios, counting compiles.
_LATER_RUNS = """
import json, warnings
from numba.core import event
import encircle
warnings.simplefilter("ignore")
with event.install_recorder("numba:compile") as rec:
    encircle.simulate("paper-sim-case1", trials=3, record="metrics")
    encircle.simulate("paper-experiment", record="metrics", seed=5)
print(json.dumps(sum(1 for _, ev in rec.buffer if ev.is_start)))
"""


def test_later_runs_of_any_length_find_their_kernels_compiled(tmp_path: Any) -> None:
    # `encircle compile` with two worker processes into an empty cache (an exact and a
    # sampled scenario: two groups, one per worker); then, in a new process, full-length
    # runs of both, with other trial counts and seeds, compile nothing.
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    cmd = [sys.executable, "-m", "encircle.cli", "compile", "paper-sim-case1",
           "paper-experiment", "--record", "metrics", "--jobs", "2"]  # fmt: skip
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "2 runs compiled" in done.stdout
    later = subprocess.run(
        [sys.executable, "-c", _LATER_RUNS], env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert later.returncode == 0, later.stderr
    assert json.loads(later.stdout) == 0


def test_the_short_run_is_two_steps_or_a_sensor_period() -> None:
    sc = encircle.load_scenario("paper-sim-case1")  # dt 0.01 s, sensor period 0.2 s
    assert short_run(sc).duration == pytest.approx(0.2)
    fine = sc.replace(**{"sensor.period": 0.01})
    assert short_run(fine).duration == pytest.approx(0.02)


def test_the_short_run_of_a_changing_team_keeps_its_last_change() -> None:
    # The rules refuse a change outside the run: the short run ends two steps after it.
    d = encircle.load_scenario("paper-sim-case1").to_dict()
    d["events"] = [{"time": 3.0, "kind": "lose", "vehicle": 4}]
    sc = encircle.load_scenario(d)
    short = short_run(sc)
    assert short.duration == pytest.approx(3.02)
    assert short.changing and len(short.epochs) == len(sc.epochs)


def test_the_default_jobs_are_every_preset_and_both_modes_on_the_vehicle_schedule() -> None:
    jobs = default_jobs()
    trials = {(j.scenario.name, j.record) for j in jobs if j.schedule == "trials"}
    assert trials == {(name, r) for name in preset_names() for r in ("full", "metrics")}
    big = [j for j in jobs if j.schedule == "vehicles"]
    assert sorted(j.scenario.mode for j in big) == ["exact", "sampled"]
    assert {j.record for j in big} == {"metrics"}


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--jobs", "0"], "--jobs: got 0, expected a whole number >= 1"),
        (["no-such-preset"], "no-such-preset"),
        (["--set", "dt=0.02"], "--set: got 'dt=0.02' without a scenario"),
        (["paper-sim-case1", "--record", "all"], "--record: got 'all'"),
    ],
)
def test_bad_compile_options_are_one_line(args: list[str], expected: str) -> None:
    result = CliRunner().invoke(app, ["compile", *args])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], result.output


def test_processes_must_be_a_whole_number() -> None:
    with pytest.raises(encircle.InputError, match="processes"):
        compile_kernels(["paper-sim-case1"], processes=0)
    with pytest.raises(encircle.ScenarioError, match="record"):
        compile_kernels(["paper-sim-case1"], records=["everything"])  # type: ignore[list-item]
