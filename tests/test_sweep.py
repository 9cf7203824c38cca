"""Sweeps: parsing and validation, seeds, storage and resumption, Dask execution, the CLI."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

import encircle
from encircle import ResultFileError, ScenarioError, SchedulerError, load_sweep
from encircle.cli import app
from encircle.sweep import cell_seed, load_sweep_spec, study_names

# 8 cells (2 x 2 x zip 2) of 3 trials in tasks of 2: 16 tasks of a few milliseconds.
TINY: dict[str, Any] = {
    "base": "paper-sim-case1",
    "trials": 3,
    "seed": 11,
    "trials_per_task": 2,
    "set": {"duration": 1.0, "dt": 0.05},
    "axes": {"filter.gain": [1.0, 5.0], "sensor.covariance": [0.001, 0.01]},
    "zip": {"vehicles.gain": [1.0, 2.0], "formation.radius": [1.5, 2.0]},
}

# 12 tasks of ~0.1 s: long enough to kill something while they run.
SLOW: dict[str, Any] = {key: value for key, value in TINY.items() if key != "zip"} | {
    "trials": 2,
    "seed": 3,
    "trials_per_task": 1,
    "set": {"duration": 2.0, "dt": 0.01},
    "axes": {"filter.gain": [1.0, 5.0, 10.0], "sensor.covariance": [0.001, 0.01]},
}

METRICS = ("final_max_abs_err_radius", "filter_rmse", "settling_time_radius")


def _toml_value(v: Any) -> str:
    return json.dumps(v)


def write_sweep(path: Path, spec: dict[str, Any]) -> Path:
    """Write a sweep mapping as TOML (quoted dotted keys)."""
    lines = []
    for key in ("base", "trials", "seed", "trials_per_task"):
        if key in spec:
            lines.append(f"{key} = {_toml_value(spec[key])}")
    for table in ("set", "axes", "zip"):
        if table in spec:
            lines.append(f"[{table}]")
            for key, value in spec[table].items():
                if isinstance(value, dict):
                    inner = ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items())
                    lines.append(f'"{key}" = {{ {inner} }}')
                else:
                    lines.append(f'"{key}" = {_toml_value(value)}')
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def results(ds: xr.Dataset) -> xr.Dataset:
    """The numbers of a sweep (no bookkeeping attributes)."""
    out = ds.drop_vars(["done"])
    out.attrs = {}
    return out


@pytest.fixture(scope="module")
def tiny_reference(tmp_path_factory: pytest.TempPathFactory) -> xr.Dataset:
    return encircle.sweep(TINY, tmp_path_factory.mktemp("tiny") / "out", workers=0)


@pytest.fixture(scope="module")
def slow_reference(tmp_path_factory: pytest.TempPathFactory) -> xr.Dataset:
    return encircle.sweep(SLOW, tmp_path_factory.mktemp("slow") / "out", workers=0)


@pytest.fixture(scope="module")
def cluster() -> Any:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as c:
        yield c


# ------------------------------------------------------------------ reference values
def test_cell_is_the_direct_simulation(tiny_reference: xr.Dataset) -> None:
    spec = load_sweep_spec({**TINY, "trials_per_task": 3})
    cell = 5
    expected_seed = int(
        np.random.SeedSequence(11, spawn_key=(cell,)).generate_state(1, np.uint64)[0] >> 1
    )
    assert spec.cell_seed(cell) == cell_seed(11, cell) == expected_seed
    direct = encircle.simulate(spec.cell_scenario(cell), trials=3, seed=expected_seed)
    pos = dict(zip(["filter.gain", "sensor.covariance", "zip"], spec.position(cell), strict=True))
    assert spec.assignment(cell) == {
        "filter.gain": 5.0,
        "sensor.covariance": 0.001,
        "vehicles.gain": 2.0,
        "formation.radius": 2.0,
    }
    for name in METRICS:
        got = tiny_reference[name].isel(pos).values
        # Trials 0-1 and 2 ran as separate tasks; a trial's numbers do not depend on its batch.
        np.testing.assert_allclose(got, direct.trial_metrics[name], rtol=1e-12, atol=1e-15)
    assert int(tiny_reference["cell_seed"].isel(pos)) == expected_seed


def test_dataset_layout(tiny_reference: xr.Dataset) -> None:
    ds = tiny_reference
    assert ds["final_max_abs_err_radius"].dims == (
        "filter.gain",
        "sensor.covariance",
        "zip",
        "trial",
    )
    assert list(ds["vehicles.gain"].values) == [1.0, 2.0]
    assert ds["formation.radius"].dims == ("zip",)
    assert ds.attrs["complete"] == 1
    assert bool(ds["done"].all())
    assert not bool(ds["diverged"].any())
    # Cells differ: different seeds and parameters give different numbers.
    values = ds["filter_rmse"].values.reshape(-1, 3)
    assert len({tuple(row) for row in values}) == values.shape[0]


def test_ranges_labels_and_nested_keys() -> None:
    spec = load_sweep_spec(
        {
            "base": "paper-sim-case1",
            "set": {"duration": 1.0, "dt": 0.05},
            "axes": {
                "sensor": {"covariance": {"start": 0.001, "stop": 0.1, "num": 3, "scale": "log"}},
                "filter.gain": {"start": 1, "stop": 2, "step": 0.25},
                "graph.edges": {
                    "values": [
                        [["target", 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6]],
                        [["target", 1], ["target", 2], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6]],
                    ],
                    "labels": ["one leader", "two leaders"],
                },
            },
        }
    )
    cov, gain, edges = spec.axes
    assert cov.values[0] == (0.001, 0.01, 0.1)
    assert gain.values[0] == (1.0, 1.25, 1.5, 1.75, 2.0)
    assert edges.coordinate(0) == ["one leader", "two leaders"]
    assert spec.n_cells == 30
    assert spec.cell_scenario(29).network.leaders == (1, 2)
    assert spec.cell_scenario(0).network.leaders == (1,)


def test_axis_over_a_list_item(tmp_path: Path) -> None:
    spec = {
        "base": "paper-sim-case1",
        "set": {"duration": 0.5, "dt": 0.05},
        "axes": {"vehicles.offset[0]": [0.2, 0.3]},
    }
    loaded = load_sweep_spec(spec)
    assert loaded.cell_scenario(1).vehicles.offset == [0.3, 0.0]
    ds = encircle.sweep(spec, tmp_path / "out", workers=0)
    assert ds["filter_rmse"].dims == ("vehicles.offset[0]", "trial")
    direct = encircle.simulate(loaded.cell_scenario(1), seed=loaded.cell_seed(1))
    got = ds["final_max_abs_err_radius"].values[1]
    np.testing.assert_allclose(got, direct.trial_metrics["final_max_abs_err_radius"], rtol=1e-12)
    with pytest.raises(ScenarioError, match=r"^axes.vehicles.offset\[2\]: .*index 2 out of range"):
        load_sweep_spec({**spec, "axes": {"vehicles.offset[2]": [0.1]}})


def test_metric_attributes_come_from_the_registry(tiny_reference: xr.Dataset) -> None:
    from encircle.metrics import METRICS

    for name in ("final_max_abs_err_radius", "settling_time_radius", "diverged"):
        assert tiny_reference[name].attrs["units"] == METRICS[name].unit
        assert tiny_reference[name].attrs["long_name"] == METRICS[name].long_name


def test_diverged_runs_are_recorded_not_fatal(tmp_path: Path) -> None:
    # RK4 with k = 100 at dt = 0.05 s is numerically unstable: NumericalError in every trial.
    spec = {
        "base": "paper-sim-case1",
        "trials": 2,
        "set": {"duration": 2.0, "dt": 0.05},
        "axes": {"vehicles.gain": [1.0, 100.0]},
    }
    ds = encircle.sweep(spec, tmp_path / "out", workers=0)
    assert ds["diverged"].values.tolist() == [[False, False], [True, True]]
    assert np.isnan(ds["final_max_abs_err_radius"].values[1]).all()
    assert np.isfinite(ds["final_max_abs_err_radius"].values[0]).all()
    t = ds["divergence_time"].values
    assert np.isnan(t[0]).all() and ((t[1] > 0) & (t[1] <= 2.0)).all()


def test_unstable_sampled_cell_refused_unless_allowed() -> None:
    spec = {
        "base": "paper-experiment",
        "set": {"duration": 4.0},
        "axes": {"sample_period": [0.2, 2.0]},
    }
    with pytest.raises(ScenarioError, match=r"^axes\.sample_period: value 2\.0 refused.*unstable"):
        load_sweep_spec(spec)
    load_sweep_spec({**spec, "set": {"duration": 4.0, "allow_unstable": True}})


# ------------------------------------------------------------------ named zip groups
GROUPS_TOML = """
base = "paper-sim-case1"
trials = 2
seed = 5
[set]
duration = 0.5
dt = 0.05
[axes]
"vehicles.offset[0]" = [0.2, 0.3]
[zip]                               # the unnamed group, as before
"vehicles.gain" = [1.0, 2.0]
[zip.filter]                        # a scenario table: the key filter.gain of the unnamed group
gain = [2.0, 4.0]
[zip.noise]                         # a named group
"sensor.covariance" = [0.001, 0.01, 0.1]
formation.radius = { start = 1.5, stop = 2.5, num = 3 }   # a range table is a value
[zip.period]
"sensor.period" = [0.1, 0.2]
"""


def test_named_zip_groups_are_crossed(tmp_path: Path) -> None:
    path = tmp_path / "groups.toml"
    path.write_text(GROUPS_TOML, encoding="utf-8")
    spec = load_sweep_spec(path)
    assert [(a.dim, a.keys) for a in spec.axes] == [
        ("vehicles.offset[0]", ("vehicles.offset[0]",)),
        ("zip", ("vehicles.gain", "filter.gain")),
        ("zip.noise", ("sensor.covariance", "formation.radius")),
        ("zip.period", ("sensor.period",)),
    ]
    assert spec.shape == (2, 2, 3, 2)
    # Within a group the keys move together; the groups are crossed (C order).
    assert spec.assignment(1 * 12 + 0 * 6 + 2 * 2 + 1) == {
        "vehicles.offset[0]": 0.3,
        "vehicles.gain": 1.0,
        "filter.gain": 2.0,
        "sensor.covariance": 0.1,
        "formation.radius": 2.5,
        "sensor.period": 0.2,
    }
    cells = {tuple(sorted(spec.assignment(c).items())) for c in range(spec.n_cells)}
    assert len(cells) == spec.n_cells == 24
    ds = encircle.sweep(path, tmp_path / "out", workers=0)
    assert ds["filter_rmse"].dims == (
        "vehicles.offset[0]",
        "zip",
        "zip.noise",
        "zip.period",
        "trial",
    )
    assert ds["formation.radius"].dims == ("zip.noise",)
    assert ds["formation.radius"].values.tolist() == [1.5, 2.0, 2.5]
    assert ds["sensor.period"].dims == ("zip.period",)
    assert ds["filter.gain"].dims == ("zip",)
    cell = 17
    # The cell's run as the sweep makes it (the metrics on the fly; a full record's metrics,
    # computed from the signals, agree with them to rounding only).
    direct = encircle.simulate(
        spec.cell_scenario(cell), trials=2, seed=spec.cell_seed(cell), record="metrics"
    )
    got = ds["final_max_abs_err_radius"].values.reshape(-1, 2)[cell]
    np.testing.assert_array_equal(got, direct.trial_metrics["final_max_abs_err_radius"])
    xr.testing.assert_identical(results(load_sweep(tmp_path / "out")), results(ds))
    from encircle.sweep.plots import summary_figures

    figures = summary_figures(ds, tmp_path / "figures", metrics=["filter_rmse"])
    assert len(figures) == 2


# Keys that take any positive number, for random groupings.
_POSITIVE_KEYS = (
    "filter.gain",
    "vehicles.gain",
    "sensor.covariance",
    "formation.radius",
    "vehicles.offset[0]",
)


@given(
    data=st.data(),
    lengths=st.lists(st.integers(1, 3), min_size=1, max_size=4),
)
def test_groups_are_a_cartesian_product_of_lockstep_keys(data: Any, lengths: list[int]) -> None:
    """Any split of keys into [axes] and named groups: the cells are the product of the
    dimensions, and within a dimension every key takes its i-th value at position i."""
    keys = data.draw(st.permutations(_POSITIVE_KEYS))[: len(lengths)]
    axes, zipped, dims = {}, {}, []
    for d, (key, n) in enumerate(zip(keys, lengths, strict=True)):
        values = [1.0 + 0.5 * i + 0.01 * d for i in range(n)]
        if data.draw(st.booleans()):
            axes[key] = values
        else:
            zipped[f"g{d}"] = {key: values}
    dims = [*axes, *(f"zip.{g}" for g in zipped)]
    spec = load_sweep_spec({**TINY, "axes": axes, "zip": zipped})
    assert [a.dim for a in spec.axes] == dims
    assert spec.n_cells == int(np.prod([len(a) for a in spec.axes]))
    seen = set()
    for cell in range(spec.n_cells):
        pos = np.unravel_index(cell, spec.shape)
        assignment = spec.assignment(cell)
        for axis, i in zip(spec.axes, pos, strict=True):
            for key, values in zip(axis.keys, axis.values, strict=True):
                assert assignment[key] == values[i]
        seen.add(tuple(sorted(assignment.items())))
    assert len(seen) == spec.n_cells


def test_plain_zip_table_keeps_its_meaning() -> None:
    nested = load_sweep_spec({**TINY, "zip": {"vehicles": {"gain": [1.0, 2.0]}}})
    quoted = load_sweep_spec({**TINY, "zip": {"vehicles.gain": [1.0, 2.0]}})
    assert nested.digest == quoted.digest
    assert [a.dim for a in nested.axes][-1] == "zip"
    ranged = load_sweep_spec({**TINY, "zip": {"vehicles.gain": {"start": 1, "stop": 2, "num": 2}}})
    assert ranged.axes[-1].values == ((1.0, 2.0),)


def test_changed_group_is_named(tmp_path: Path) -> None:
    small = {**TINY, "axes": {}, "zip": {"a": {"filter.gain": [1.0, 2.0]}}}
    encircle.sweep(small, tmp_path / "out", workers=0)
    changed = {**small, "zip": {"a": {"filter.gain": [1.0, 3.0]}}}
    with pytest.raises(ScenarioError, match=r"different sweep \(changed: zip\.a\)"):
        encircle.sweep(changed, tmp_path / "out", workers=0)


# -------------------------------------------------------------- storage, resumption
def test_interrupted_then_resumed_computes_only_missing(
    tmp_path: Path, tiny_reference: xr.Dataset
) -> None:
    out = tmp_path / "out"

    def stop_after_five(done: int, total: int) -> None:
        if done == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        encircle.sweep(TINY, out, workers=0, progress=stop_after_five)
    before = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "cells").iterdir()}
    assert len(before) == 5
    assert not (out / "sweep.nc").exists()
    partial = load_sweep(out)
    assert partial.attrs["complete"] == 0
    assert int(partial["done"].sum()) < partial["done"].size
    assert np.isnan(partial["filter_rmse"].where(~partial["done"])).all()

    seen: list[int] = []
    ds = encircle.sweep(TINY, out, workers=0, progress=lambda d, t: seen.append(d))
    after = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "cells").iterdir()}
    assert seen == list(range(6, 17))  # 11 of 16 tasks run on resumption
    assert {k: after[k] for k in before} == before  # stored tasks untouched
    assert len(after) == 16
    xr.testing.assert_identical(results(ds), results(tiny_reference))
    xr.testing.assert_identical(results(load_sweep(out)), results(tiny_reference))
    # A finished sweep run again computes nothing.
    again: list[int] = []
    encircle.sweep(TINY, out, workers=0, progress=lambda d, t: again.append(d))
    assert again == []


def test_killed_process_then_resumed(tmp_path: Path, slow_reference: xr.Dataset) -> None:
    sweep_file = write_sweep(tmp_path / "slow.toml", SLOW)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(encircle.__file__).parents[1])])}
    cmd = [sys.executable, "-c", "import sys; from encircle.cli import entry; sys.exit(entry())"]
    proc = subprocess.Popen(
        [*cmd, "sweep", str(sweep_file), "--out", str(out), "--workers", "0", "-q"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        cells = out / "cells"
        if cells.exists() and len(list(cells.glob("*.npz"))) >= 3:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    stored = sorted(p.name for p in (out / "cells").glob("*.npz"))
    assert 3 <= len(stored) < 12, "the process finished before it could be killed"
    assert not (out / "sweep.nc").exists()
    seen: list[int] = []
    ds = encircle.sweep(sweep_file, out, workers=0, progress=lambda d, t: seen.append(d))
    assert len(seen) == 12 - len(stored)
    xr.testing.assert_identical(results(ds), results(slow_reference))


def test_changed_sweep_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    small = {**TINY, "axes": {"filter.gain": [1.0]}, "zip": {}}
    encircle.sweep(small, out, workers=0)
    changed = {**small, "trials": 4, "axes": {"filter.gain": [2.0]}}
    with pytest.raises(
        ScenarioError, match=r"different sweep \(changed: trials, axes.filter.gain\)"
    ):
        encircle.sweep(changed, out, workers=0)


def test_damaged_store_files_are_result_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ResultFileError, match=r"no sweep manifest\.json"):
        load_sweep(tmp_path)
    out = tmp_path / "out"
    small = {**TINY, "axes": {"filter.gain": [1.0]}, "zip": {}}

    def stop_after_one(done: int, total: int) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        encircle.sweep(small, out, workers=0, progress=stop_after_one)
    (task_file,) = (out / "cells").glob("*.npz")
    task_file.write_bytes(b"not an npz file")
    with pytest.raises(ResultFileError, match=r"cannot read this stored task"):
        load_sweep(out)
    # Run again, the damaged task is recomputed (not refused) and reads back.
    assert bool(encircle.sweep(small, out, workers=0)["done"].values.all())
    assert bool(load_sweep(out)["done"].values.all())
    (out / "sweep.nc").unlink()  # so that the manifest is read
    (out / "manifest.json").write_text("{ damaged", encoding="utf-8")
    with pytest.raises(ResultFileError, match="cannot read the sweep manifest"):
        load_sweep(out)


def test_unreachable_scheduler_is_a_scheduler_error(tmp_path: Path) -> None:
    with pytest.raises(
        SchedulerError, match=r"^scheduler: got 'tcp://127.0.0.1:1', no Dask scheduler answered"
    ):
        encircle.sweep(TINY, tmp_path / "out", scheduler="tcp://127.0.0.1:1")
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------- Dask
def test_same_numbers_in_process_on_cluster_and_any_worker_count(
    tmp_path: Path, tiny_reference: xr.Dataset, cluster: Any
) -> None:
    on_cluster = encircle.sweep(TINY, tmp_path / "two", scheduler=cluster.scheduler_address)
    one_worker = encircle.sweep(TINY, tmp_path / "one", workers=1)
    xr.testing.assert_identical(results(on_cluster), results(tiny_reference))
    xr.testing.assert_identical(results(one_worker), results(tiny_reference))


def test_worker_killed_mid_sweep(tmp_path: Path, slow_reference: xr.Dataset, cluster: Any) -> None:
    from distributed import Client

    out = tmp_path / "out"
    with Client(cluster) as client:
        pids = client.run(os.getpid)
        victim = sorted(pids.values())[0]
        state: dict[str, int] = {}

        def killer() -> None:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                cells = out / "cells"
                n = len(list(cells.glob("*.npz"))) if cells.exists() else 0
                if n >= 2:
                    os.kill(victim, signal.SIGKILL)
                    state["killed_at"] = n
                    return
                time.sleep(0.005)

        thread = threading.Thread(target=killer)
        thread.start()
        ds = encircle.sweep(SLOW, out, scheduler=client)
        thread.join()
        assert "killed_at" in state and state["killed_at"] < 12
        # The nanny restarted the worker: a new process took the victim's place.
        assert victim not in client.run(os.getpid).values()
    xr.testing.assert_identical(results(ds), results(slow_reference))


# ----------------------------------------------------------------------------- CLI
runner = CliRunner()


@pytest.mark.parametrize(
    ("content", "field"),
    [
        ('[axes]\n"filter.gian" = [1.0, 2.0]\n', "axes.filter.gian"),
        ('[axes]\n"filter.gain" = []\n', "axes.filter.gain"),
        ('[zip]\n"filter.gain" = [1.0, 2.0]\n"vehicles.gain" = [1.0]\n', "zip.vehicles.gain"),
        ('[axes]\n"filter.gain" = [1.0, -2.0]\n', "axes.filter.gain"),
        (
            '[axes]\n"sensor.covariance" = { start = 0.0, stop = 1.0, num = 3, scale = "log" }\n',
            "axes.sensor.covariance",
        ),
        (
            '[zip.noise]\n"filter.gain" = [1.0, 2.0]\n"sensor.covariance" = [0.1]\n',
            "zip.noise.sensor.covariance",
        ),
        ('[zip.noise]\n"filter.gian" = [1.0, 2.0]\n', "zip.noise.filter.gian"),
        ('[zip.a]\n"filter.gain" = [1.0]\n[zip.b]\n"filter.gain" = [2.0]\n', "zip.b.filter.gain"),
        ('[axes]\n"filter.gain" = [1.0]\n[zip.b]\n"filter.gain" = [2.0]\n', "zip.b.filter.gain"),
        ("[zip.noise]\n", "zip.noise"),
        ('[zip.noise]\n"filter.gain" = [1.0, -2.0]\n', "zip.noise.filter.gain"),
    ],
    ids=[
        "unknown-key",
        "empty-axis",
        "zip-lengths",
        "refused-value",
        "log-range-at-zero",
        "group-lengths",
        "group-unknown-key",
        "key-in-two-groups",
        "key-in-axes-and-group",
        "empty-group",
        "group-refused-value",
    ],
)
def test_bad_sweep_file_exits_2_naming_the_field(tmp_path: Path, content: str, field: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(f'base = "paper-sim-case1"\ntrials = 2\n{content}', encoding="utf-8")
    res = runner.invoke(app, ["sweep", str(path), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    assert res.output.startswith(f"error: {field}:"), res.output
    assert len(res.output.strip().splitlines()) == 1
    assert "Traceback" not in res.output
    assert not (tmp_path / "out").exists()


def test_unknown_key_suggests_and_refused_value_explains(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"did you mean 'filter\.gain'"):
        load_sweep_spec({"base": "paper-sim-case1", "axes": {"filter.gian": [1.0]}})
    with pytest.raises(ScenarioError, match=r"axes.filter.gain: value -2.0 refused: filter.gain"):
        load_sweep_spec({"base": "paper-sim-case1", "axes": {"filter.gain": [1.0, -2.0]}})


def test_cli_dry_run_then_run(tmp_path: Path, tiny_reference: xr.Dataset) -> None:
    path = write_sweep(tmp_path / "tiny.toml", TINY)
    out = tmp_path / "out"
    dry = runner.invoke(app, ["sweep", str(path), "--dry-run", "--out", str(out)])
    assert dry.exit_code == 0, dry.output
    assert "cells 8, trials per cell 3, tasks 16" in dry.output
    assert "agent-steps (trials x vehicles x steps) 2.88e+03" in dry.output  # 8*3*6*20
    assert not out.exists()
    res = runner.invoke(
        app, ["sweep", str(path), "--out", str(out), "--workers", "0", "-q", "--no-figures"]
    )
    assert res.exit_code == 0, res.output
    xr.testing.assert_identical(results(load_sweep(out)), results(tiny_reference))
    assert not (out / "figures").exists()


def test_summary_figures(tmp_path: Path, tiny_reference: xr.Dataset) -> None:
    from encircle.sweep.plots import summary_figures

    paths = summary_figures(tiny_reference, tmp_path / "figures", metrics=["filter_rmse"])
    assert sorted(p.name for p in paths) == ["filter_rmse-heatmap.png", "filter_rmse.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_sweep_module_does_not_import_heavy_dependencies() -> None:
    code = (
        "import sys, encircle, encircle.sweep; "
        "print(sorted(m for m in ('dask', 'distributed', 'matplotlib', 'xarray', 'rich') "
        "if m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(encircle.__file__).parents[1])}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "[]", out.stderr


def test_sweep_is_the_function_whatever_is_imported() -> None:
    import encircle.sweep.plots
    from encircle.sweep import execute, sweep

    assert encircle.sweep is sweep is execute.sweep
    assert callable(encircle.sweep)


def test_studies_ship_and_validate() -> None:
    assert {"filter-noise", "sampled-stability"} <= set(study_names())
    noise = load_sweep_spec("filter-noise")
    assert noise.shape == (5, 4, 4)
    stab = load_sweep_spec("sampled-stability")
    assert stab.base.allow_unstable and not stab.base.filter.enabled


@pytest.mark.parametrize("damage", ["truncated", "wrong-key", "forged"])
def test_a_damaged_cell_is_named_then_recomputed(tmp_path: Path, damage: str) -> None:
    out = tmp_path / "out"
    small = {**TINY, "axes": {"filter.gain": [1.0]}, "zip": {}}
    reference = encircle.sweep(small, out, workers=0)
    task_file = sorted((out / "cells").glob("*.npz"))[0]
    raw = task_file.read_bytes()
    if damage == "truncated":
        task_file.write_bytes(raw[: len(raw) // 2])
    else:
        with np.load(task_file) as data:
            arrays = {name: data[name] for name in data.files}
        if damage == "wrong-key":
            arrays["renamed"] = arrays.pop("diverged")
        else:
            arrays["diverged"] = ~arrays["diverged"]  # a plausible edit, caught by the digest
        np.savez(task_file, **arrays)
    (out / "sweep.nc").unlink()
    with pytest.raises(ResultFileError, match=r"cannot read this stored task") as info:
        load_sweep(out)
    assert task_file.name in str(info.value)
    assert "\n" not in str(info.value)
    again = encircle.sweep(small, out, workers=0)
    xr.testing.assert_identical(results(again), results(reference))


def test_huge_sweeps_refused_before_they_are_built(tmp_path: Path) -> None:
    base = 'base = "paper-sim-case1"\n'
    cases = {
        "trials": base + "trials = 1000000000000\n",
        "step": base + '[axes]\n"filter.gain" = { start = 1.0, stop = 2.0, step = 1e-12 }\n',
        "cells": base
        + '[axes]\n"filter.gain" = { start = 1.0, stop = 2.0, num = 2000 }\n'
        + '"vehicles.gain" = { start = 1.0, stop = 2.0, num = 2000 }\n',
    }
    for name, text in cases.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(text, encoding="utf-8")
        res = runner.invoke(app, ["sweep", "--dry-run", str(path)])
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert res.exit_code == 2, (name, res.output)
        assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
        assert "Traceback" not in res.output


# ------------------------------------------------------- stores damaged by type, not just bytes
ONE_CELL: dict[str, Any] = {**TINY, "axes": {"filter.gain": [1.0]}, "zip": {}}


@pytest.fixture(scope="module")
def one_cell(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, xr.Dataset]:
    """A finished one-cell sweep (two tasks) to copy and damage, and its dataset."""
    out = tmp_path_factory.mktemp("one") / "out"
    return out, encircle.sweep(ONE_CELL, out, workers=0)


def _copy_store(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    (dst / "sweep.nc").unlink()  # so that the manifest and the cells are read
    return dst


def _forge(out: Path, task_file: Path, arrays: dict[str, Any]) -> None:
    """Write ``arrays`` as ``task_file`` and record its SHA-256, as the sweep would."""
    import hashlib
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    task_file.write_bytes(buf.getvalue())
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    manifest["cells"][task_file.name] = hashlib.sha256(buf.getvalue()).hexdigest()
    (out / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")


@pytest.mark.parametrize("damage", ["fifo", "dev-zero", "strings", "folder"])
def test_a_cell_that_is_not_a_task_file_is_refused_then_recomputed(
    tmp_path: Path, one_cell: tuple[Path, xr.Dataset], damage: str
) -> None:
    import os

    out = _copy_store(one_cell[0], tmp_path / "out")
    task_file = sorted((out / "cells").glob("*.npz"))[0]
    if damage == "strings":
        # The right keys and shapes, and a digest that matches: strings, not numbers.
        with np.load(task_file) as data:
            arrays = {name: data[name].astype(str) for name in data.files}
        _forge(out, task_file, arrays)
    else:
        task_file.unlink()
        if damage == "fifo":
            os.mkfifo(task_file)
        elif damage == "folder":
            task_file.mkdir()
        else:
            if not Path("/dev/zero").exists():
                pytest.skip("no /dev/zero here")
            task_file.symlink_to("/dev/zero")
    # What `view` reads: refused at once (a FIFO is never opened, /dev/zero never read).
    with pytest.raises(ResultFileError, match=r"cannot read this stored task|of numbers") as info:
        load_sweep(out)
    assert task_file.name in str(info.value)
    if damage == "folder":
        # Not a file the store wrote: named, and left for the user to remove.
        with pytest.raises(ResultFileError, match="a folder in the place of a task file"):
            encircle.sweep(ONE_CELL, out, workers=0)
        return
    again = encircle.sweep(ONE_CELL, out, workers=0)
    xr.testing.assert_identical(results(again), results(one_cell[1]))


@pytest.mark.parametrize(
    ("edit", "text"),
    [
        (lambda m: m.update(cells="x"), "its 'cells' is str, expected dict"),
        (lambda m: m.update(tasks="2"), "its 'tasks' is str, expected int"),
        (lambda m: m.update(fingerprint=[1]), "its 'fingerprint' is list"),
        (lambda m: m["cells"].update({"c0000000-t000000-000002.npz": 7}), "SHA-256 as text"),
        (lambda m: m.update(deep=[[[[[[[[[[[[[[[[[[[[0]]]]]]]]]]]]]]]]]]]]), "nested too deep"),
        (lambda m: m.update(digest=1), "its 'digest' is int"),
    ],
    ids=["cells", "tasks", "fingerprint", "digest-of-a-cell", "nested", "digest"],
)
def test_a_manifest_of_the_wrong_types_is_one_error(
    tmp_path: Path, one_cell: tuple[Path, xr.Dataset], edit: Any, text: str
) -> None:
    out = _copy_store(one_cell[0], tmp_path / "out")
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    edit(manifest)
    (out / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    for attempt in (lambda: load_sweep(out), lambda: encircle.sweep(ONE_CELL, out, workers=0)):
        with pytest.raises(ResultFileError, match=re.escape(text)):
            attempt()


def test_a_manifest_nested_past_the_stack_is_one_error(
    tmp_path: Path, one_cell: tuple[Path, xr.Dataset]
) -> None:
    out = _copy_store(one_cell[0], tmp_path / "out")
    (out / "manifest.json").write_text("[" * 100_000 + "]" * 100_000, encoding="utf-8")
    with pytest.raises(ResultFileError, match="nested too deep"):
        load_sweep(out)


def test_cells_of_another_version_are_refused_or_recomputed(
    tmp_path: Path, one_cell: tuple[Path, xr.Dataset]
) -> None:
    from encircle.version import numbers_digest

    out = _copy_store(one_cell[0], tmp_path / "out")
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    assert manifest["numbers"] == numbers_digest()
    # Cells stored by other code: its numbers may differ, so one study cannot mix them.
    task_file = sorted((out / "cells").glob("*.npz"))[0]
    with np.load(task_file) as data:
        arrays = {name: data[name] for name in data.files}
    arrays["final_max_abs_err_radius"] = arrays["final_max_abs_err_radius"] + 1.0
    _forge(out, task_file, arrays)
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    manifest.update(encircle_version="0.0.9", numbers="0" * 64)
    (out / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"cells computed by encircle 0\.0\.9.*--recompute"):
        encircle.sweep(ONE_CELL, out, workers=0)
    res = runner.invoke(
        app,
        [
            "sweep",
            str(write_sweep(tmp_path / "s.toml", ONE_CELL)),
            "-o",
            str(out),
            "-q",
            "-w",
            "0",
            "--no-figures",
        ],
    )
    assert res.exit_code == 2 and "--recompute" in res.stderr
    again = encircle.sweep(ONE_CELL, out, workers=0, recompute=True)
    xr.testing.assert_identical(results(again), results(one_cell[1]))
    assert json.loads((out / "manifest.json").read_text(encoding="utf-8"))["numbers"] == (
        numbers_digest()
    )
