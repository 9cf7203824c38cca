"""Robotics logs: Rerun's .rrd and Foxglove's MCAP, read back with the libraries' own readers.

Every vehicle has its entities or channels, each holds one message per
recorded instant, and the poses and errors equal the result's (MCAP writes
doubles: equal; Rerun keeps positions in float32: equal to float32 rounding).
Logs written live by the runtime's world equal the world's own record.
"""

from __future__ import annotations

import importlib.util
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from cases import small
from encircle.cli import app
from encircle.io import load_result
from encircle.logs import LOG_FILES, open_log, trail_spacing, write_logs
from encircle.runtime import RuntimeConfig
from encircle.scenario import load_scenario
from encircle.simulate import simulate
from test_runtime import FIVE, LocalRun

# float32 keeps 24 bits: relative rounding 2**-24.
F32 = 2.0**-23


def read_mcap(path: Path) -> dict[str, list[Any]]:
    """Every message by topic: decoded protobuf objects, JSON as dicts; with log times."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, list[Any]] = defaultdict(list)
    factory = DecoderFactory()
    with path.open("rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            assert schema is not None
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                decoded = json.loads(message.data)
            else:
                decoder = factory.decoder_for(channel.message_encoding, schema)
                assert decoder is not None, channel.topic
                decoded = decoder(message.data)
            out[channel.topic].append((message.log_time, decoded))
    return out


def read_rrd(path: Path) -> dict[str, Any]:
    """Every entity's rows: {entity: {column: list}} from Rerun's own reader."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            out[chunk.entity_path][name].extend(batch.column(name).to_pylist())
    return out


def yaw(q: Any) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def check_mcap(path: Path, result: Any) -> None:
    got = read_mcap(path)
    n, n_t = result.scenario.vehicles.count, result.time.size
    times = [round(t * 1e9) for t in result.time]
    for i in range(n):
        poses = got[f"/vehicle_{i + 1}/pose"]
        assert [t for t, _ in poses] == times
        assert [p.pose.position.x for _, p in poses] == result["x"][0, :, i].tolist()
        assert [p.pose.position.y for _, p in poses] == result["y"][0, :, i].tolist()
        turn = np.array([yaw(p.pose.orientation) for _, p in poses]) - result["theta"][0, :, i]
        np.testing.assert_allclose(np.angle(np.exp(1j * turn)), 0.0, rtol=0, atol=1e-12)
        errors = got[f"/vehicle_{i + 1}/errors"]
        assert len(errors) == n_t
        assert [e["radius"] for _, e in errors] == result["err_radius"][0, :, i].tolist()
        assert [e["heading"] for _, e in errors] == result["err_heading"][0, :, i].tolist()
    assert len(got["/target/pose"]) == n_t == len(got["/scene"])
    scene = got["/scene"][-1][1].entities[0]
    assert len(scene.arrows) == n and len(scene.spheres) == n + 1
    assert len(got["/trails"]) == math.ceil(n_t / trail_spacing(n_t))
    assert len(got["/trails"][-1][1].entities[0].lines) == n


def check_rrd(path: Path, result: Any) -> None:
    got = read_rrd(path)
    n, n_t = result.scenario.vehicles.count, result.time.size
    for i in range(n):
        rows = got[f"/world/vehicle/{i + 1}"]
        assert len(rows["time"]) == n_t
        seconds = [t.total_seconds() for t in rows["time"]]
        np.testing.assert_allclose(seconds, result.time, rtol=0, atol=1e-9)
        origins = np.array([o[0] for o in rows["Arrows2D:origins"]])
        np.testing.assert_allclose(origins[:, 0], result["x"][0, :, i], rtol=F32, atol=F32)
        np.testing.assert_allclose(origins[:, 1], result["y"][0, :, i], rtol=F32, atol=F32)
        vectors = np.array([v[0] for v in rows["Arrows2D:vectors"]])
        heading = np.arctan2(vectors[:, 1], vectors[:, 0])
        expected = np.angle(np.exp(1j * result["theta"][0, :, i]))
        np.testing.assert_allclose(np.angle(np.exp(1j * (heading - expected))), 0, atol=1e-6)
        errors = np.array(got[f"/errors/{i + 1}"]["Scalars:scalars"])
        assert errors.shape == (n_t, 3)
        np.testing.assert_array_equal(errors[:, 0], result["err_radius"][0, :, i])
        assert len(got[f"/world/point/{i + 1}"]["time"]) == n_t
        assert len(got[f"/world/trail/{i + 1}"]["time"]) == math.ceil(n_t / trail_spacing(n_t))
    assert len(got["/world/target"]["time"]) == n_t == len(got["/world/circle"]["time"])


@pytest.fixture(scope="module")
def result() -> Any:
    return simulate(load_scenario(small(duration=2.0)), trials=1)


def test_logs_of_a_result_read_back_equal(result: Any, tmp_path: Path) -> None:
    files = write_logs(result, tmp_path, ["mcap", "rerun"])
    assert [f.name for f in files] == [LOG_FILES["mcap"], LOG_FILES["rerun"]]
    assert not list(tmp_path.glob(".*partial"))
    check_mcap(tmp_path / "run.mcap", result)
    check_rrd(tmp_path / "run.rrd", result)


def test_cli_run_writes_the_logs_and_overwrite_clears_them(tmp_path: Path) -> None:
    source = tmp_path / "small.toml"
    source.write_text(load_scenario(small()).to_toml(), encoding="utf-8")
    out = tmp_path / "run"
    args = ["run", str(source), "--out", str(out), "--no-plots", "-q"]
    got = CliRunner().invoke(app, [*args, "--rerun", "--mcap"])
    assert got.exit_code == 0, got.output
    saved = load_result(out)
    check_mcap(out / "run.mcap", saved)
    check_rrd(out / "run.rrd", saved)
    got = CliRunner().invoke(app, [*args, "--overwrite"])
    assert got.exit_code == 0, got.output
    assert not (out / "run.rrd").exists() and not (out / "run.mcap").exists()
    got = CliRunner().invoke(app, [*args, "--overwrite", "--record", "metrics", "--rerun"])
    assert got.exit_code == 2
    assert "--rerun" in got.output and len(got.output.strip().splitlines()) == 1


def test_world_writes_the_logs_live(tmp_path: Path) -> None:
    sc = FIVE.replace(duration=2.0)
    run = LocalRun(sc, RuntimeConfig())
    samples = run.world.n_steps + 1
    run.world.logs = [
        open_log("mcap", tmp_path / "run.mcap", sc, samples),
        open_log("rerun", tmp_path / "run.rrd", sc, samples),
    ]
    run.run()
    for log in run.world.logs:
        log.close()
    assert run.world.done
    record = run.world.result()
    check_mcap(tmp_path / "run.mcap", record)
    check_rrd(tmp_path / "run.rrd", record)


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("zenoh") is None, reason="the runtime extra (eclipse-zenoh) is absent"
)
def test_launch_writes_the_logs_live_beside_the_result(tmp_path: Path) -> None:
    from encircle.runtime import launch

    sc = FIVE.replace(duration=1.0)
    path = tmp_path / "five.json"
    path.write_text(json.dumps(sc.to_dict()), encoding="utf-8")
    report = launch(path, tmp_path / "out", RuntimeConfig(team="logs"), live=["rerun", "mcap"])
    assert report.world["complete"], report.health
    check_mcap(tmp_path / "out" / "run.mcap", report.result)
    check_rrd(tmp_path / "out" / "run.rrd", report.result)
    assert not (tmp_path / "out" / "logs" / "run.rrd").exists()
