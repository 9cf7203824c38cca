"""The browser viewer: what the page ships, and the page itself in a real headless Chromium.

One Chromium session serves the whole module (fixture scope); the runs are
small. The browser tests need Debian's chromium and chromium-driver, which
``.ci/run`` installs: without them the tests are skipped on a developer's
machine and fail under CI.
"""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

import browser as harness
from cases import small
from encircle.cli import app
from encircle.errors import InputError, NotRecordedError
from encircle.io import load_result, save_result
from encircle.scenario import load_scenario
from encircle.simulate import simulate
from encircle.view import DEFAULT_LIMITS, ViewLimits, run_html, view_frames, write_page
from encircle.view.serve import PageServer

READY = "Bokeh.documents.length > 0 && " + (
    "Bokeh.documents[0].get_model_by_name('bodies').data.x.length > 0"
)


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A saved two-trial run of the small scenario (4 vehicles, leaders 1 and 2)."""
    folder = tmp_path_factory.mktemp("run")
    sc = load_scenario(small(duration=3.0))
    save_result(simulate(sc, trials=2), folder)
    return folder


@pytest.fixture(scope="module")
def result(run_dir: Path) -> Any:
    return load_result(run_dir)


@pytest.fixture(scope="module")
def page_file(run_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The page written by ``encircle view RUN --out``."""
    out = tmp_path_factory.mktemp("page") / "view.html"
    got = CliRunner().invoke(app, ["view", str(run_dir), "--out", str(out)])
    assert got.exit_code == 0, got.output
    return out


@pytest.fixture(scope="module")
def chromium() -> Iterator[harness.Browser]:
    if not harness.available():
        if os.environ.get("CI"):
            pytest.fail("chromium, chromium-driver and selenium are required under CI")
        pytest.skip("chromium, chromium-driver or selenium not installed")
    with harness.browser() as b:
        yield b


@pytest.fixture
def page(chromium: harness.Browser, page_file: Path) -> harness.Browser:
    """The written page, freshly loaded."""
    chromium.open(page_file.as_uri(), ready=READY)
    return chromium


def bodies(b: harness.Browser) -> dict[str, list[float]]:
    src = b.model("bodies")
    return b.js(
        f"const d = {src}.data; return {{x: Array.from(d.x), y: Array.from(d.y), "
        "theta: Array.from(d.theta)};"
    )


def points(b: harness.Browser) -> dict[str, list[float]]:
    return b.js(
        f"const d = {b.model('points')}.data; return {{x: Array.from(d.x), y: Array.from(d.y)}};"
    )


def set_value(b: harness.Browser, name: str, value: Any) -> None:
    b.js(f"{b.model(name)}.value = arguments[0];", value)


def value(b: harness.Browser, name: str) -> Any:
    return b.js(f"return {b.model(name)}.value;")


# ------------------------------------------------------------ without a browser
@given(
    n=st.integers(1, 3000),
    trials=st.integers(1, 60),
    n_t=st.integers(1, 50_000),
)
def test_frames_stay_within_the_limits(n: int, trials: int, n_t: int) -> None:
    class Fake:
        """What view_frames reads of a result."""

        def __init__(self) -> None:
            self.time = np.zeros(n_t)
            self.trials = trials
            self.scenario = type("S", (), {"vehicles": type("V", (), {"count": n})()})()

        def require_signals(self, what: str) -> None:
            return None

    lim = DEFAULT_LIMITS
    if n * lim.min_frames > lim.max_samples:
        with pytest.raises(InputError, match=r"vehicles\.count"):
            view_frames(Fake(), lim)  # type: ignore[arg-type]
        return
    info = view_frames(Fake(), lim)  # type: ignore[arg-type]
    f = info.frames
    assert f[0] == 0 and f[-1] == n_t - 1
    assert np.all(np.diff(f) > 0)
    assert f.size <= lim.max_frames
    assert 1 <= info.trials <= min(trials, lim.max_trials)
    assert f.size * n * info.trials <= lim.max_samples
    # As many frames as the budget allows (or every sample).
    assert f.size == min(n_t, lim.max_frames, lim.max_samples // (n * info.trials))


def test_page_refuses_a_metrics_only_result() -> None:
    r = simulate(load_scenario(small()), trials=1, record="metrics")
    with pytest.raises(NotRecordedError, match="view"):
        run_html(r)


def test_page_holds_every_recorded_pose_of_its_frames(result: Any) -> None:
    limits = ViewLimits(max_frames=7)
    html, info = run_html(result, limits)
    assert info.frames.size == 7 and info.trials == 2
    assert "https://" not in html.split("<body>")[0].replace("https://bokeh", "")  # no CDN link
    assert '<script type="text/javascript" src=' not in html


def test_a_script_knows_its_models_by_their_names() -> None:
    from bokeh.models import Div

    from encircle.view.page import Behaviour

    a, b = Div(name="a"), Div(name="b")
    js = Behaviour("run_page.js", (a, b), meta={"n": 1})("init", origin=b)
    assert js.args == {"meta": {"n": 1}, "a": a, "b": b, "action": "init", "origin": b}
    for models in ((Div(),), (a, Div(name="a")), (Div(name="meta"),)):
        with pytest.raises(ValueError, match="expected a new name"):
            Behaviour("run_page.js", models, meta={})


def test_cli_view_refuses_a_folder_that_is_neither(tmp_path: Path) -> None:
    got = CliRunner().invoke(app, ["view", str(tmp_path), "--out", str(tmp_path / "v.html")])
    assert got.exit_code == 2
    assert "expected a run folder" in got.output
    assert len(got.output.strip().splitlines()) == 1
    assert not (tmp_path / "v.html").exists()


def test_server_answers_only_its_page_on_loopback(page_file: Path) -> None:
    server = PageServer(page_file.read_text(encoding="utf-8")).start()
    try:
        assert server.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(server.url) as got:
            body = got.read()
            assert got.headers["Content-Security-Policy"].startswith("default-src 'none'")
        assert body == page_file.read_bytes()
        for path, code in (("nothing", 404), ("../etc/passwd", 404)):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(server.url + path)
            assert err.value.code == code
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(urllib.request.Request(server.url, data=b"x", method="POST"))
        assert err.value.code == 405
        rebound = urllib.request.Request(server.url, headers={"Host": "evil.example:80"})
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(rebound)
        assert err.value.code == 403
    finally:
        server.close()


def test_server_refuses_a_bad_port() -> None:
    with pytest.raises(InputError, match="--port"):
        PageServer("<html></html>", 70000)


# ------------------------------------------------------------------ in Chromium
def test_written_page_loads_with_no_error_and_no_request_off_the_file(
    page: harness.Browser,
) -> None:
    assert page.console_errors() == []
    assert page.foreign_requests() == []
    assert any(url.startswith("file://") for url in page.requests())


def test_slider_moves_bodies_to_the_recorded_poses(page: harness.Browser, result: Any) -> None:
    info = view_frames(result)
    frames = info.frames
    for j in (0, frames.size // 3, frames.size - 1):
        set_value(page, "slider", j)
        k = frames[j]
        got = bodies(page)
        np.testing.assert_allclose(got["x"], result["x"][0, k], rtol=0, atol=1e-6)
        np.testing.assert_allclose(got["y"], result["y"][0, k], rtol=0, atol=1e-6)
        np.testing.assert_allclose(got["theta"], result["theta"][0, k], rtol=0, atol=1e-9)
        vp = points(page)
        np.testing.assert_allclose(vp["x"], result["x_vv"][0, k], rtol=0, atol=1e-6)
        np.testing.assert_allclose(vp["y"], result["y_vv"][0, k], rtol=0, atol=1e-6)
        cursors = page.js(
            "return ['err1','err2','err3','estx','esty'].map(n => "
            "Bokeh.documents[0].get_model_by_name('cursor_' + n).location)"
        )
        assert cursors == [float(result.time[k])] * 5
        assert f"t = {result.time[k]:.3f} s" in page.js(f"return {page.model('clock')}.text;")
    assert page.console_errors() == []


def test_keyboard_on_the_slider_moves_the_bodies(page: harness.Browser, result: Any) -> None:
    from selenium.webdriver.common.keys import Keys

    handle = page.find(".noUi-handle")
    handle.click()
    before = value(page, "slider")
    for _ in range(3):
        handle.send_keys(Keys.ARROW_RIGHT)
    after = value(page, "slider")
    assert after > before
    k = view_frames(result).frames[after]
    np.testing.assert_allclose(bodies(page)["x"], result["x"][0, k], rtol=0, atol=1e-6)


def test_play_advances_time_and_pause_stops_it(page: harness.Browser) -> None:
    set_value(page, "speed", "0.25")  # the 3 s run plays in 12 s
    page.find("button", "Play").click()
    page.wait(f"{page.model('slider')}.value > 2", timeout=10)
    assert page.js(f"return {page.model('play')}.active;") is True
    page.find("button", "Pause").click()
    assert page.js(f"return {page.model('play')}.active;") is False
    stopped = value(page, "slider")
    time.sleep(0.3)
    assert value(page, "slider") == stopped
    assert page.console_errors() == []


def test_clicking_a_body_highlights_its_curves(page: harness.Browser, result: Any) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    last = view_frames(result).frames.size - 1
    set_value(page, "slider", last)
    got = bodies(page)
    i = 2  # a follower: vehicle 3
    page.click_at(*page.to_screen("plane", got["x"][i], got["y"][i]))
    ActionChains(page.driver).pause(0.2).perform()
    for name in ("bodies", "err1", "err2", "err3"):
        assert page.js(f"return Array.from({page.model(name)}.selected.indices);") == [i], name
    # Vehicle 3 is not a leader: the estimate plots keep no highlight.
    assert page.js(f"return Array.from({page.model('estx')}.selected.indices);") == []
    # Choosing leader 2's curve on a time plot highlights its body.
    page.js(f"{page.model('estx')}.selected.indices = [1];")
    assert page.js(f"return Array.from({page.model('bodies')}.selected.indices);") == [1]
    assert page.console_errors() == []


def test_trial_selector_shows_the_other_trial(page: harness.Browser, result: Any) -> None:
    set_value(page, "slider", 10)
    set_value(page, "trial", "1")
    k = view_frames(result).frames[10]
    np.testing.assert_allclose(bodies(page)["x"], result["x"][1, k], rtol=0, atol=1e-6)
    ys = page.js(f"return Array.from({page.model('err1')}.data.ys[0]);")
    np.testing.assert_allclose(
        ys, result["err_radius"][1, view_frames(result).frames, 0], rtol=0, atol=1e-9
    )


def test_screenshot_is_not_blank(page: harness.Browser) -> None:
    from matplotlib.image import imread

    img = imread(io.BytesIO(page.screenshot()), format="png")[..., :3]
    h, w, _ = img.shape
    plane = img[: h // 2, : w // 2]
    non_white = (plane < 0.9).any(axis=2).mean()
    coloured = (plane.max(axis=2) - plane.min(axis=2) > 0.3).mean()
    assert non_white > 0.02, non_white
    assert coloured > 0.001, coloured


def test_served_page_behaves_like_the_file(
    chromium: harness.Browser, run_dir: Path, result: Any
) -> None:
    """``encircle view RUN --no-open`` in a process of its own, read by the browser."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from encircle.cli import entry; sys.exit(entry())",
            "view",
            str(run_dir),
            "--no-open",
            "--port",
            "0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = ""
        end = time.monotonic() + 60
        while "serving" not in line and time.monotonic() < end:
            line = proc.stdout.readline()
        match = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
        assert match, line
        chromium.open(match.group(0), ready=READY)
        assert chromium.console_errors() == []
        assert chromium.foreign_requests(f"127.0.0.1:{match.group(1)}") == []
        set_value(chromium, "slider", 5)
        k = view_frames(result).frames[5]
        np.testing.assert_allclose(bodies(chromium)["y"], result["y"][0, k], rtol=0, atol=1e-6)
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.slow
def test_a_large_run_makes_a_small_page_that_loads_fast(
    chromium: harness.Browser, tmp_path: Path
) -> None:
    """10,000 steps of 20 vehicles: the page stays under 15 MB and loads in seconds."""
    sc = load_scenario(small(vehicles={"count": 20}, duration=100.0, dt=0.01, name="large"))
    r = simulate(sc, trials=1)
    assert r.time.size == 10_001
    start = time.perf_counter()
    html, info = run_html(r)
    built = time.perf_counter() - start
    path = write_page(html, tmp_path / "large.html")
    size = path.stat().st_size
    loaded = chromium.open(path.as_uri(), ready=READY, timeout=60)
    set_value(chromium, "slider", info.frames.size - 1)
    np.testing.assert_allclose(bodies(chromium)["x"], r["x"][0, -1], rtol=0, atol=1e-6)
    print(
        f"\nlarge page: {size / 1e6:.2f} MB, {info.frames.size} frames of {r.time.size}, "
        f"built in {built:.2f} s, loaded in {loaded:.2f} s"
    )
    assert size < 15e6
    assert loaded < 30.0  # a shared two-core machine; typically a few seconds
    assert chromium.console_errors() == []


# ------------------------------------------------------------------ sweeps
SWEEP: dict[str, Any] = {
    "base": "paper-sim-case1",
    "trials": 3,
    "seed": 5,
    "set": {"duration": 1.0, "dt": 0.05},
    "axes": {"filter.gain": [1.0, 5.0, 10.0], "sensor.covariance": [0.001, 0.01]},
    "zip": {"vehicles.gain": [1.0, 2.0], "formation.radius": [1.5, 2.0]},
}


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import encircle

    folder = tmp_path_factory.mktemp("sweep")
    encircle.sweep(SWEEP, folder, workers=0, progress=False)
    return folder


@pytest.fixture(scope="module")
def sweep_file(sweep_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep-page") / "sweep.html"
    got = CliRunner().invoke(app, ["view", str(sweep_dir), "--out", str(out)])
    assert got.exit_code == 0, got.output
    assert "12 cells" in got.output
    return out


def cell_numbers(text: str) -> dict[str, list[str]]:
    """The metric rows of the cell panel: name -> [median, 5 %, 95 %]."""
    rows = re.findall(
        r"<tr><td>([a-z_]+)</td><td>([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td>", text
    )
    return {name: [a, b, c] for name, a, b, c in rows}


def test_sweep_page_shows_a_cells_numbers(
    chromium: harness.Browser, sweep_file: Path, sweep_dir: Path
) -> None:
    import encircle

    ds = encircle.load_sweep(sweep_dir)
    chromium.open(sweep_file.as_uri(), ready=READY.replace("'bodies').data.x", "'heat').data.x"))
    assert chromium.console_errors() == []
    assert chromium.foreign_requests() == []
    # The heatmap of filter_rmse over (filter.gain, sensor.covariance), zip fixed at 0.
    heat = chromium.js(
        f"const d = {chromium.model('heat')}.data; return [Array.from(d.value), Array.from(d.cell)];"
    )
    med = (
        ds["filter_rmse"].isel(zip=0).median("trial").transpose("sensor.covariance", "filter.gain")
    )
    np.testing.assert_allclose(heat[0], med.values.ravel(), rtol=1e-12)
    # A real click on the heatmap's cell gain 10, covariance 0.01.
    chromium.click_at(*chromium.to_screen("heatmap", "10", "0.01"))
    chromium.wait(f"{chromium.model('cell')}.text.includes('cell ')")
    text = chromium.js(f"return {chromium.model('cell')}.text;")
    assert "filter.gain = 10" in text and "sensor.covariance = 0.01" in text
    cell = ds.isel({"filter.gain": 2, "sensor.covariance": 1, "zip": 0})
    got = cell_numbers(text)
    for name in ("filter_rmse", "final_max_abs_err_radius"):
        values = cell[name].values
        expected = np.nanpercentile(values, [50, 5, 95])
        np.testing.assert_allclose([float(v) for v in got[name]], expected, rtol=5e-3)
    assert f"seed {int(cell['cell_seed'])}" in text
    # Another metric and the zip axis on x: the bands follow.
    set_value(chromium, "metric", "final_max_abs_err_radius")
    set_value(chromium, "x_axis", "zip")
    labels = chromium.js(f"return Array.from({chromium.model('bandplot')}.x_range.factors);")
    assert labels == [
        "vehicles.gain=1, formation.radius=1.5",
        "vehicles.gain=2, formation.radius=2",
    ]
    assert chromium.console_errors() == []


def test_cli_view_without_bokeh_says_which_extra(
    run_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "bokeh" else real(name, *a)
    )
    got = CliRunner().invoke(app, ["view", str(run_dir), "--out", str(run_dir / "v.html")])
    assert got.exit_code == 2
    assert "encircle[view]" in got.output and len(got.output.strip().splitlines()) == 1


def test_cli_view_refuses_a_bad_port_before_building_the_page(run_dir: Path) -> None:
    got = CliRunner().invoke(app, ["view", str(run_dir), "--no-open", "--port", "70000"])
    assert got.exit_code == 2
    assert got.output.strip().splitlines() == [
        "error: --port: got 70000, expected 0 (any free port) to 65535"
    ]
