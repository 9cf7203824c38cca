"""Run folders on disk: ``save_result`` and ``load_result`` round trips, file contents."""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr

import encircle
from cases import small
from encircle.io import load_result, save_result
from encircle.io.run_folder import result_of_dataset
from encircle.layout import UNITS, VEHICLE_VARS
from encircle.metrics import METRICS

SMALL: dict[str, Any] = small(sensor={"covariance": [[0.01, 0.002], [0.002, 0.02]], "period": 0.1})


@pytest.fixture(scope="module")
def multi() -> encircle.Result:
    return encircle.simulate(SMALL, trials=3, seed=11, first_trial=4)


def assert_same(a: encircle.Result, b: encircle.Result) -> None:
    assert a.scenario.to_dict() == b.scenario.to_dict()
    assert (a.seed, a.first_trial, a.complete, a.message) == (
        b.seed,
        b.first_trial,
        b.complete,
        b.message,
    )
    np.testing.assert_array_equal(a.time, b.time)
    assert a.data.keys() == b.data.keys()
    for name in a.data:
        assert a.data[name].shape == b.data[name].shape, name
        np.testing.assert_array_equal(a.data[name], b.data[name], err_msg=name)


@pytest.mark.parametrize("trials", [1, 3])
def test_save_load_round_trip(tmp_path: Path, trials: int) -> None:
    result = encircle.simulate(SMALL, trials=trials, seed=2)
    written = save_result(result, tmp_path / "r")
    assert [p.name for p in written] == ["result.nc", "metrics.json", "scenario.toml"]
    loaded = load_result(tmp_path / "r")
    assert_same(loaded, result)
    # Derived quantities work on the loaded object and agree.
    assert loaded.metrics == result.metrics
    for name in ("err_radius", "err_spacing", "err_heading"):
        np.testing.assert_array_equal(loaded[name], result[name])
    # Followers' filter variables are NaN and stay NaN.
    follower = np.asarray(result.scenario.network.followers) - 1
    assert np.isnan(loaded["filter_x"][:, :, follower]).all()


def test_netcdf_contents(tmp_path: Path, multi: encircle.Result) -> None:
    save_result(multi, tmp_path)
    with xr.open_dataset(tmp_path / "result.nc", engine="h5netcdf") as ds:
        for var in ds.data_vars:
            name = str(var)
            if name.startswith("count_"):  # the safety counts, with the registry's units
                assert ds[var].attrs["units"] == METRICS[name.removeprefix("count_")].unit
            else:
                assert ds[var].attrs["units"] == UNITS[name][0]
        assert {"count_safety_infeasible", "count_start_redraws"} <= set(ds.data_vars)
        assert set(VEHICLE_VARS) <= set(ds.data_vars)
        assert ds["x"].dims == ("trial", "time", "vehicle")
        assert ds["trial"].values.tolist() == [4, 5, 6]
        assert ds.attrs["encircle_version"] == encircle.__version__
        assert int(ds.attrs["seed"]) == 11 and int(ds.attrs["first_trial"]) == 4
        assert int(ds.attrs["complete"]) == 1
        stored = encircle.load_scenario(tomllib.loads(ds.attrs["scenario"]))
    assert stored.to_dict() == multi.scenario.to_dict()
    assert (tmp_path / "scenario.toml").read_text() == multi.scenario.to_toml()


def test_metrics_json(tmp_path: Path, multi: encircle.Result) -> None:
    save_result(multi, tmp_path)
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["metrics"] == multi.metrics
    assert doc["trials"] == 3 and doc["seed"] == 11 and doc["first_trial"] == 4
    for name, values in multi.trial_metrics.items():
        stored = [math.nan if v is None else v for v in doc["trial_metrics"][name]]
        np.testing.assert_array_equal(stored, values)
    assert doc["units"]["settling_time_radius"] == "s"
    assert "analysis" in doc


def test_metrics_json_with_undefined_metrics(tmp_path: Path) -> None:
    # Filter off: filter_rmse is undefined (NaN per trial) and must be JSON null.
    result = encircle.simulate({**SMALL, "filter": {"enabled": False}}, trials=2)
    save_result(result, tmp_path)
    text = (tmp_path / "metrics.json").read_text()
    assert "NaN" not in text
    doc = json.loads(text)
    assert doc["metrics"]["filter_rmse"] is None
    assert doc["trial_metrics"]["filter_rmse"] == [None, None]


def test_csv_is_tidy_and_exact(tmp_path: Path, multi: encircle.Result) -> None:
    import pandas as pd

    save_result(multi, tmp_path, csv=True)
    frame = pd.read_csv(tmp_path / "result.csv")
    n_t, n = multi.time.size, 4
    assert list(frame.columns[:3]) == ["trial", "time", "vehicle"]
    assert len(frame) == 3 * n_t * n
    assert sorted(frame["trial"].unique()) == [4, 5, 6]
    frame = frame.sort_values(["trial", "time", "vehicle"])
    for name in ("x", "theta", "filter_y", "err_radius"):
        np.testing.assert_array_equal(
            frame[name].to_numpy().reshape(3, n_t, n), multi[name], err_msg=name
        )
    # Target columns repeat the target's value on every vehicle row.
    np.testing.assert_array_equal(
        frame["target_x"].to_numpy().reshape(3, n_t, n),
        np.broadcast_to(multi["target_x"][None, :, None], (3, n_t, n)),
    )


def test_mat_file(tmp_path: Path, multi: encircle.Result) -> None:
    from scipy.io import loadmat

    save_result(multi, tmp_path, mat=True)
    mat = loadmat(tmp_path / "result.mat")
    np.testing.assert_array_equal(mat["x"], multi["x"])
    np.testing.assert_array_equal(mat["time"].ravel(), multi.time)
    np.testing.assert_array_equal(mat["target_y"].ravel(), multi["target_y"])
    assert str(mat["scenario"][0]) == multi.scenario.to_toml()
    assert int(mat["seed"].ravel()[0]) == 11


def test_partial_result_round_trip(tmp_path: Path) -> None:
    diverging = {"duration": 10.0, "dt": 0.1, "vehicles": {"gain": 40.0}}
    with pytest.raises(encircle.NumericalError) as info:
        encircle.simulate(diverging)
    partial = info.value.result
    save_result(partial, tmp_path)
    loaded = load_result(tmp_path)
    assert not loaded.complete and loaded.message == partial.message
    assert_same(loaded, partial)
    assert loaded.time[-1] < info.value.time


def test_load_result_errors(tmp_path: Path) -> None:
    # An unreadable, foreign or damaged file is a ResultFileError naming the file.
    with pytest.raises(encircle.ResultFileError, match=r"result\.nc"):
        load_result(tmp_path / "missing")
    xr.Dataset({"a": ("t", np.zeros(3))}).to_netcdf(tmp_path / "result.nc", engine="h5netcdf")
    with pytest.raises(encircle.ResultFileError, match="no stored scenario") as info:
        load_result(tmp_path)
    assert info.value.path == str(tmp_path / "result.nc")
    (tmp_path / "result.nc").write_text("not netcdf")
    with pytest.raises(encircle.ResultFileError, match="cannot read"):
        load_result(tmp_path)


def test_foreign_or_invalid_files_name_the_file(tmp_path: Path, multi: encircle.Result) -> None:
    file = tmp_path / "result.nc"
    # A stored scenario but none of a result's variables.
    ds = xr.Dataset({"a": ("t", np.zeros(3))})
    ds.attrs["scenario"] = multi.scenario.to_toml()
    ds.to_netcdf(file, engine="h5netcdf")
    with pytest.raises(
        encircle.ResultFileError, match="expected a result written by encircle"
    ) as info:
        load_result(file)
    assert info.value.path == str(file)
    # A stored scenario that is not valid.
    ds.attrs["scenario"] = "duration = -1.0\n"
    ds.to_netcdf(file, engine="h5netcdf")
    with pytest.raises(encircle.ResultFileError, match=r"stored scenario is not valid.*duration"):
        load_result(tmp_path)
    # A damaged file: the first half of a real one.
    save_result(multi, tmp_path / "ok")
    data = (tmp_path / "ok" / "result.nc").read_bytes()
    file.write_bytes(data[: len(data) // 2])
    with pytest.raises(encircle.ResultFileError, match="cannot read") as info:
        load_result(tmp_path)
    assert str(file) in str(info.value)
    # Every ResultFileError is bad input (the CLI exits 2).
    assert issubclass(encircle.ResultFileError, encircle.InputError)


@pytest.mark.parametrize("record", ["metrics", 3])
def test_round_trip_of_each_record_mode_is_bit_identical(tmp_path: Path, record: str | int) -> None:
    result = encircle.simulate(SMALL, trials=2, seed=5, record=record)
    save_result(result, tmp_path)
    loaded = load_result(tmp_path)
    assert loaded.record == result.record
    assert loaded.trials == result.trials
    np.testing.assert_array_equal(loaded.time, result.time)
    for name in result.data:
        np.testing.assert_array_equal(loaded.data[name], result.data[name], err_msg=name)
    for name, values in result.trial_metrics.items():
        np.testing.assert_array_equal(loaded.trial_metrics[name], values, err_msg=name)
    for name, values in result.error_quantiles.items():
        np.testing.assert_array_equal(loaded.error_quantiles[name], values, err_msg=name)


def test_metrics_json_units_and_analysis_come_from_their_sources(
    tmp_path: Path, multi: encircle.Result, monkeypatch: pytest.MonkeyPatch
) -> None:
    from encircle import io
    from encircle.io import run_folder
    from encircle.metrics import SUMMARY_METRICS

    analysis = encircle.analyze(multi.scenario)
    # A given analysis is written as is, without computing another one.
    monkeypatch.setattr(run_folder, "analyze", lambda _sc: pytest.fail("analysed twice"))
    save_result(multi, tmp_path, analysis=analysis)
    doc = json.loads((tmp_path / io.METRICS_FILE).read_text())
    assert doc["units"] == {m.name: m.unit for m in SUMMARY_METRICS}
    assert doc["analysis"] == json.loads(json.dumps(analysis.to_dict(), allow_nan=False))
    # The circle's safety feasibility, computed for this team.
    assert doc["analysis"]["safety"]["neighbour_spacing"] == pytest.approx(
        analysis.safety["neighbour_spacing"]  # type: ignore[index]
    )


def test_metrics_only_result_cannot_be_written_as_signals(tmp_path: Path) -> None:
    result = encircle.simulate(SMALL, trials=2, record="metrics")
    for option in ("csv", "mat"):
        with pytest.raises(encircle.InputError, match=f"^{option}: .*keeps no signals"):
            save_result(result, tmp_path, **{option: True})


@pytest.mark.parametrize("record", ["full", 3, "metrics"])
def test_safety_metrics_and_counts_survive_the_round_trip(
    tmp_path: Path, record: str | int
) -> None:
    from encircle.metrics import SAFETY_METRICS

    # Random starts inside a small region: the safe starts are redrawn (nonzero counts).
    sc = encircle.load_scenario("paper-sim-case1").replace(
        **{"safety.enabled": True, "duration": 2.0}
    )
    result = encircle.simulate(sc, trials=3, seed=3, record=record)
    assert result.counts is not None and result.counts["start_redraws"].sum() > 0
    save_result(result, tmp_path)
    loaded = load_result(tmp_path)
    for m in SAFETY_METRICS:
        before, after = result.trial_metrics[m.name], loaded.trial_metrics[m.name]
        np.testing.assert_array_equal(after, before, err_msg=m.name)
        # What the run counted is read back, never a NaN in its place; only the deadlock
        # test, which needs the filter's status on every step, is absent from a full record.
        if record != "full" or m.name != "safety_deadlocks":
            assert np.isfinite(after).all(), m.name
    assert loaded.metrics == result.metrics


def test_saving_reuses_what_the_run_computed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from encircle import analysis
    from encircle.filters import FilterOperators
    from encircle.jsondata import to_json_data

    sc = encircle.load_scenario("paper-experiment").replace(duration=1.0)
    result = encircle.simulate(sc, record="metrics")
    assert result.setup is not None and result.setup.stability is not None
    with monkeypatch.context() as m:
        # The run built the filter operators and computed both spectral radii at T_s.
        m.setattr(FilterOperators, "euler_spectral_radius", lambda *_a: pytest.fail("again"))
        m.setattr(analysis, "FilterOperators", lambda *_a: pytest.fail("operators rebuilt"))
        m.setattr(analysis, "sampled_spectral_radius", lambda *_a: pytest.fail("radius again"))
        save_result(result, tmp_path)
    doc = json.loads((tmp_path / "metrics.json").read_text())
    # The same analysis as one computed from scratch.
    fresh = to_json_data(encircle.analyze(sc).to_dict())
    assert doc["analysis"] == json.loads(json.dumps(fresh, allow_nan=False))
    # A result read back has no setup: its analysis is computed again, and agrees.
    assert load_result(tmp_path).setup is None


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory, multi: encircle.Result) -> xr.Dataset:
    """The dataset of ``multi``'s result.nc, as load_result reads it."""
    folder = tmp_path_factory.mktemp("saved")
    save_result(multi, folder)
    return xr.load_dataset(folder / "result.nc", engine="h5netcdf")


def _edited(src: xr.Dataset, edit: Any, *, scenario: dict[str, Any] | None = None) -> xr.Dataset:
    """A copy of the dataset ``src`` with ``edit(ds)`` applied."""
    ds = src.copy(deep=True)
    if scenario is not None:
        data = tomllib.loads(ds.attrs["scenario"])
        for table, values in scenario.items():
            data[table] = {**data.get(table, {}), **values} if isinstance(values, dict) else values
        ds.attrs["scenario"] = encircle.scenario.dumps_toml(data)
    return edit(ds) or ds


def _reversed_time(ds: xr.Dataset) -> xr.Dataset:
    return ds.assign_coords(time=ds["time"].values[::-1].copy())


def _nan_time(ds: xr.Dataset) -> xr.Dataset:
    t = ds["time"].values.copy()
    t[3] = np.nan
    return ds.assign_coords(time=t)


#: (id, scenario change, dataset change, text of the refusal): each contradicts the arrays.
MISMATCHES: list[tuple[str, dict[str, Any] | None, Any, str]] = [
    ("vehicle-count", {"vehicles": {"count": 5}}, None, "expected (3, 31, 5)"),
    ("longer-dt", {"dt": 0.1}, None, "times off the run's grid"),
    ("shorter-dt", {"dt": 0.025}, None, "2 step(s) of dt = 0.025 s apart"),
    ("shorter-duration", {"duration": 0.5}, None, "after the duration"),
    ("longer-duration", {"duration": 4.0}, None, "a complete run that ends at 1.5 s of 4 s"),
    ("record-kind", None, lambda ds: ds.attrs.update(record="3"), "with record = 3, expected 3"),
    ("reversed-time", None, _reversed_time, "times that do not increase"),
    ("nan-time", None, _nan_time, "non-finite time"),
    ("string-array", None, lambda ds: ds.assign(x=ds["x"].astype(str)), "type <U"),
]


@pytest.mark.parametrize(
    ("scenario", "edit", "text"),
    [m[1:] for m in MISMATCHES],
    ids=[m[0] for m in MISMATCHES],
)
def test_a_stored_scenario_that_contradicts_the_arrays_is_refused(
    tmp_path: Path, saved: xr.Dataset, scenario: Any, edit: Any, text: str
) -> None:
    ds = _edited(saved, edit or (lambda ds: None), scenario=scenario)
    with pytest.raises(encircle.ResultFileError, match=re.escape(text)) as info:
        result_of_dataset(ds, "bad/result.nc")
    assert info.value.path == "bad/result.nc"
    if scenario is not None and "vehicles" in scenario:
        # The same through the file that `plot` and `view` read.
        (tmp_path / "bad").mkdir()
        ds.to_netcdf(tmp_path / "bad" / "result.nc", engine="h5netcdf")
        with pytest.raises(encircle.ResultFileError, match=re.escape(text)):
            load_result(tmp_path / "bad")


@pytest.mark.parametrize("kind", ["fifo", "device", "folder"])
def test_a_result_that_is_not_a_regular_file_is_refused_unopened(tmp_path: Path, kind: str) -> None:
    file = tmp_path / "result.nc"
    if kind == "fifo":
        os.mkfifo(file)
    elif kind == "device":
        if not Path("/dev/zero").exists():
            pytest.skip("no /dev/zero here")
        file.symlink_to("/dev/zero")
    else:
        (file / "result.nc").mkdir(parents=True)  # load_result(file) reads file/result.nc
    expected = {"fifo": "a FIFO", "device": "a character device", "folder": "a folder"}[kind]
    with pytest.raises(encircle.ResultFileError, match=expected):
        load_result(file)


def test_a_damaged_result_leaves_no_noise_behind(
    tmp_path: Path, saved: xr.Dataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gc
    import sys

    saved.to_netcdf(tmp_path / "result.nc", engine="h5netcdf")
    raw = bytearray((tmp_path / "result.nc").read_bytes())
    raw[100:4000] = bytes(3900)  # the superblock survives, the object headers do not
    (tmp_path / "result.nc").write_bytes(bytes(raw))
    heard: list[Any] = []
    monkeypatch.setattr(sys, "unraisablehook", heard.append)
    with pytest.raises(encircle.ResultFileError, match="damaged or foreign"):
        load_result(tmp_path)
    gc.collect()
    # h5netcdf's half-opened file raised from its __del__ ("Exception ignored in ...").
    assert heard == []


def test_save_result_replaces_a_run_only_when_asked(tmp_path: Path, multi: encircle.Result) -> None:
    save_result(multi, tmp_path, csv=True)
    (tmp_path / "notes.txt").write_text("mine", encoding="utf-8")
    with pytest.raises(encircle.InputError, match="holds another run"):
        save_result(multi, tmp_path)
    assert (tmp_path / "result.csv").is_file()  # nothing was cleared
    save_result(multi, tmp_path, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "metrics.json",
        "notes.txt",
        "result.nc",
        "scenario.toml",
    ]


def test_a_flipped_data_byte_inside_a_chunk_is_refused_by_its_checksum(
    tmp_path: Path, multi: encircle.Result
) -> None:
    """A result.nc that HDF5 still reads (its structure and its compressed stream intact)
    but one of whose data bytes changed: only the chunk's fletcher32 checksum tells, and
    load_result refuses it. (Without the checksums the same file loads, with a wrong x.)"""
    import zlib

    import h5py

    save_result(multi, tmp_path)
    file = tmp_path / "result.nc"
    with h5py.File(file, "r+") as h5:
        for name in multi.data:
            assert h5[name].fletcher32, name  # every variable is checksummed
        ds = h5["x"]
        assert ds.compression == "gzip" and not ds.shuffle
        mask, raw = ds.id.read_direct_chunk((0,) * ds.ndim)
        # The chunk is the deflate stream, then its 4-byte checksum (the last filter).
        data = bytearray(zlib.decompress(raw[:-4]))
        data[len(data) // 2] ^= 0x10
        ds.id.write_direct_chunk((0,) * ds.ndim, zlib.compress(bytes(data), 4) + raw[-4:], mask)
    with pytest.raises(encircle.ResultFileError, match="cannot read") as info:
        load_result(tmp_path)
    assert str(file) in str(info.value)
