"""The screenshots of docs/viewing.md, taken in headless Chromium by the tests' browser harness.

    python docs/scripts/view_screenshots.py docs/figures

writes ``view-run.png`` (the page of a Case 1 run at t = 12 s, vehicle 3
clicked) and ``view-sweep.png`` (the page of a small filter-gain by noise
sweep, one cell clicked). Needs Debian's chromium and chromium-driver.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

import browser as harness  # noqa: E402  # the tests' harness, on the path above
import encircle  # noqa: E402
from encircle.view import run_html, write_page  # noqa: E402
from encircle.view.pages import page_of  # noqa: E402

SWEEP = {
    "base": "paper-sim-case1",
    "trials": 4,
    "seed": 3,
    "set": {"duration": 20.0},
    "axes": {"filter.gain": [0.5, 1.0, 2.0, 5.0], "sensor.covariance": [0.001, 0.01, 0.1]},
}


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp, harness.browser(1200, 900) as b:
        sc = encircle.load_scenario("paper-sim-case1").replace(duration=30.0)
        result = encircle.simulate(sc)
        html, info = run_html(result)
        page = write_page(html, Path(tmp) / "run.html")
        b.open(page.as_uri(), ready="Bokeh.documents.length > 0")
        frame = int((info.frames <= result.time.searchsorted(12.0)).sum()) - 1
        b.js(f"{b.model('slider')}.value = arguments[0];", frame)
        xs = b.js(f"const d = {b.model('bodies')}.data; return [d.x[2], d.y[2]];")
        b.click_at(*b.to_screen("plane", xs[0], xs[1]))
        assert b.console_errors() == [], b.console_errors()
        (out / "view-run.png").write_bytes(b.screenshot())

        folder = Path(tmp) / "sweep"
        encircle.sweep(SWEEP, folder, workers=0, progress=False)
        html, _ = page_of(folder)
        page = write_page(html, Path(tmp) / "sweep.html")
        b.driver.set_window_size(1200, 1250)
        b.open(page.as_uri(), ready="Bokeh.documents.length > 0")
        b.click_at(*b.to_screen("heatmap", "2", "0.01"))
        assert b.console_errors() == [], b.console_errors()
        (out / "view-sweep.png").write_bytes(b.screenshot())


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/figures"))
