"""A headless Chromium driven through Selenium, for the viewer's tests and the docs' screenshots.

Debian's ``chromium`` and ``chromium-driver`` (``.ci/run`` installs them when
missing). The browser starts with a fresh profile in a temporary folder and
none of its own traffic (no component updates, sync or background
networking), so every request the log shows is the page's. The console and
the network are read from Chromium's logs (``goog:loggingPrefs``).

A module of helpers, not tests: ``tests/test_view.py`` and
``docs/scripts/view_screenshots.py`` use it.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any
from urllib.parse import urlparse

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"

#: Flags of a headless Chromium run as root in a container (see the module docstring).
FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--disable-extensions",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
    "--window-size=1280,1000",
)


def available() -> bool:
    """Whether Chromium and its driver are installed, with Selenium."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return False
    return shutil.which(CHROMIUM) is not None and shutil.which(CHROMEDRIVER) is not None


class Browser:
    """One headless Chromium session (see :func:`browser`)."""

    def __init__(self, driver: Any) -> None:
        self.driver = driver
        self._console: list[dict[str, Any]] = []
        self._requests: list[str] = []

    def open(
        self, url: str, *, ready: str = "Bokeh.documents.length > 0", timeout: float = 30.0
    ) -> float:
        """Load ``url``; wait until the JavaScript ``ready`` is true. Returns the seconds taken."""
        self.drain()
        self._console.clear()
        self._requests.clear()
        start = time.perf_counter()
        self.driver.get(url)
        self.wait(ready, timeout)
        return time.perf_counter() - start

    def wait(self, condition: str, timeout: float = 10.0) -> None:
        """Wait until the JavaScript expression ``condition`` is true."""
        end = time.monotonic() + timeout
        while True:
            try:
                if self.driver.execute_script(f"return !!({condition});"):
                    return
            except Exception:  # the page may still be loading
                pass
            if time.monotonic() > end:
                raise TimeoutError(f"the page did not satisfy {condition!r} within {timeout} s")
            time.sleep(0.05)

    def js(self, code: str, *args: Any) -> Any:
        """Run ``code`` (a function body; ``arguments[i]`` are ``args``) and return its value."""
        return self.driver.execute_script(code, *args)

    def model(self, name: str) -> str:
        """JavaScript for the Bokeh model called ``name`` of the page's document."""
        return f"Bokeh.documents[0].get_model_by_name({json.dumps(name)})"

    def find(self, css: str, text: str | None = None) -> Any:
        """The first element matching ``css`` (containing ``text``), shadow roots included.

        Bokeh draws its widgets inside shadow roots, which CSS selectors of the
        document do not enter.
        """
        element = self.js(
            """
            const [css, text] = arguments;
            function search(root) {
              for (const el of root.querySelectorAll(css)) {
                if (text === null || el.textContent.includes(text)) return el;
              }
              for (const el of root.querySelectorAll('*')) {
                if (el.shadowRoot) { const r = search(el.shadowRoot); if (r) return r; }
              }
              return null;
            }
            return search(document);
            """,
            css,
            text,
        )
        if element is None:
            raise LookupError(f"no element {css!r}" + (f" with {text!r}" if text else ""))
        return element

    def to_screen(self, plot: str, x: Any, y: Any) -> tuple[float, float]:
        """Viewport pixel of data point (x, y) (numbers or factors) of the figure named ``plot``.

        Read from the figure's view: its box on the page and its frame's scales.
        """
        sx, sy = self.js(
            """
            const [name, x, y] = arguments;
            const p = Bokeh.documents[0].get_model_by_name(name);
            function find(v) {
              if (v.model === p) return v;
              for (const c of (v.child_views || [])) { const r = find(c); if (r) return r; }
              return null;
            }
            let v = null;
            for (const r of Bokeh.index.roots) v = v || find(r);
            const box = v.el.getBoundingClientRect();
            return [box.left + v.frame.x_scale.compute(x), box.top + v.frame.y_scale.compute(y)];
            """,
            plot,
            x,
            y,
        )
        return float(sx), float(sy)

    def click_at(self, sx: float, sy: float) -> None:
        """A real mouse click at viewport pixel (sx, sy)."""
        from selenium.webdriver.common.actions.action_builder import ActionBuilder

        actions = ActionBuilder(self.driver)
        actions.pointer_action.move_to_location(round(sx), round(sy)).click()
        actions.perform()

    def drain(self) -> None:
        """Move Chromium's pending console and network entries into this object."""
        for entry in self.driver.get_log("browser"):
            self._console.append(entry)
        for entry in self.driver.get_log("performance"):
            message = json.loads(entry["message"])["message"]
            if message.get("method") == "Network.requestWillBeSent":
                self._requests.append(message["params"]["request"]["url"])

    def console_errors(self) -> list[str]:
        """Console messages of level SEVERE since the page was opened."""
        self.drain()
        return [e["message"] for e in self._console if e.get("level") == "SEVERE"]

    def requests(self) -> list[str]:
        """Every URL the page requested since it was opened."""
        self.drain()
        return list(self._requests)

    def foreign_requests(self, allowed_host: str | None = None) -> list[str]:
        """Requests other than the page's own data, its file, and ``allowed_host`` (host:port)."""
        out = []
        for url in self.requests():
            parts = urlparse(url)
            if parts.scheme in ("data", "blob", "file", "about"):
                continue
            if allowed_host is not None and parts.scheme == "http" and parts.netloc == allowed_host:
                continue
            out.append(url)
        return out

    def screenshot(self) -> bytes:
        """The window as PNG bytes."""
        return self.driver.get_screenshot_as_png()

    def element_screenshot(self, css: str) -> bytes:
        """The first element matching ``css`` as PNG bytes."""
        from selenium.webdriver.common.by import By

        return self.driver.find_element(By.CSS_SELECTOR, css).screenshot_as_png


@contextmanager
def browser(width: int = 1280, height: int = 1000) -> Iterator[Browser]:
    """A headless Chromium session with a fresh profile, closed (and its profile removed) after."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="encircle-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--window-size={width},{height}")
    options.add_argument(f"--user-data-dir={profile}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    try:
        driver.set_window_size(width, height)
        # The start page's own requests (its new-tab page) are not the pages' under test.
        driver.get("about:blank")
        time.sleep(0.5)
        driver.get_log("browser")
        driver.get_log("performance")
        yield Browser(driver)
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
