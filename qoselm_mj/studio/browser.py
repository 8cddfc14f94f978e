"""The studio's page in a real browser: headless Chromium (the system's, e.g. Debian's
`chromium`) driven by Playwright, for the browser tests and `qoselm-mj bench studio`.

Playwright is not asked to download a browser: it launches the Chromium found at
$QOSELM_MJ_CHROMIUM, /usr/bin/chromium or on PATH.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-dev-shm-usage", "--disable-extensions", "--no-first-run",
                 "--disable-component-update", "--disable-sync"]


def chromium_path() -> str | None:
    env = os.environ.get("QOSELM_MJ_CHROMIUM")
    if env:
        return env if os.path.isfile(env) else None
    for name in ("/usr/bin/chromium", "chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


def why_no_browser() -> str | None:
    """None when the page can be driven here, else why not (one line)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[dev]')"
    if chromium_path() is None:
        return ("no Chromium at $QOSELM_MJ_CHROMIUM, /usr/bin/chromium or on PATH "
                "(apt-get install chromium)")
    return None


@contextmanager
def chromium():
    """A headless Chromium (Playwright's sync API)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium_path(), headless=True,
                                     args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


class StudioPage:
    """One studio page, with the moves a user makes (drags in world metres) and waits
    for what the page draws."""

    def __init__(self, browser, url, width=1280, height=820):
        # bypass_csp: Playwright's waits evaluate strings, which the page's policy forbids.
        self.page = browser.new_page(viewport={"width": width, "height": height},
                                     bypass_csp=True)
        self.errors = []
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.response = self.page.goto(url)
        if self.response is not None and self.response.ok:
            self.page.wait_for_selector("body[data-ready]")
            self.wait_path()

    def close(self):
        self.page.close()

    # -- reading the page -------------------------------------------------------------

    def js(self, expr, arg=None):
        return self.page.evaluate(expr, arg)

    @property
    def state(self) -> dict:
        return self.js("window.studio.state")

    @property
    def version(self) -> int:
        return self.js("window.studio.version")

    def result(self) -> dict:
        return self.js("window.studio.result")

    def length_text(self) -> str:
        return self.page.inner_text("#shortest-length")

    def problems(self) -> list[str]:
        return self.page.locator("#problems li").all_inner_texts()

    def wait_path(self, timeout=30_000):
        """Until the shortest path of the page's latest change is drawn."""
        self.page.wait_for_function(
            "window.studio && window.studio.pathVersion === window.studio.version && "
            "document.body.dataset.pathVersion == window.studio.version", timeout=timeout)

    def wait_check(self, timeout=30_000):
        """Until `scenario check`'s verdict on the page's latest change is shown."""
        self.page.wait_for_function(
            "document.body.dataset.checkVersion == window.studio.version", timeout=timeout)

    def wait_agent(self, timeout=60_000):
        """Until the agent's path of the page's latest change is drawn."""
        self.page.wait_for_function(
            "window.studio.agentVersion === window.studio.version && "
            "document.body.dataset.agentVersion == window.studio.version", timeout=timeout)

    def bench(self, key: str, version: int, field: str = "ms") -> float | None:
        """Milliseconds from change `version` to its path ('path') or the agent's ('agent')
        drawn, as the page measured them (performance.now, after the next frame);
        field 'response_ms': to the server's answer arriving, before drawing."""
        rows = self.js(f"window.studio.bench.{key}")
        ms = [r.get(field) for r in rows if r["version"] == version]
        return ms[-1] if ms else None

    # -- doing things -----------------------------------------------------------------

    def screen(self, x, y):
        p = self.js("([x, y]) => window.studio.screen(x, y)", [x, y])
        return p["x"], p["y"]

    def drag_screen(self, a, b, steps=8):
        m = self.page.mouse
        m.move(*a)
        m.down()
        for k in range(1, steps + 1):
            m.move(a[0] + (b[0] - a[0]) * k / steps, a[1] + (b[1] - a[1]) * k / steps)
        m.up()

    def drag(self, xy0, xy1, steps=8):
        """Drag from world point xy0 to world point xy1 (metres)."""
        self.drag_screen(self.screen(*xy0), self.screen(*xy1), steps)

    def click_world(self, x, y):
        self.page.mouse.click(*self.screen(x, y))

    def handle(self, kind):
        """Screen centre of the selection's handle ('resize', 'rotate', 'heading', 'radius')."""
        box = self.page.locator(f'[data-kind="{kind}"]').bounding_box()
        return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

    def key(self, keys):
        self.page.locator("#arena").focus()
        self.page.keyboard.press(keys)

    def set_field(self, key, value):
        f = self.page.locator(f"#field-{key}")
        f.fill(str(value))
        f.press("Enter")
        f.evaluate("e => e.blur()")
