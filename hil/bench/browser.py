"""Headless Chromium on the dashboard's page, through selenium: what the browser test and the
watch benchmark look at.

It drives the system's browser (Debian's ``chromium`` and ``chromedriver``; selenium is told
both paths, so it never downloads one). ``missing()`` says why there is none here. In the page,
``install_probe`` hooks the ``streaming`` signal (BokehJS emits it when a stream from the
server lands) of the page clock (the page streams the newest frame's t into it last in each
update) and of the plots' sources: each landing is recorded with the browser's clock and the
newest t, to be read back after the run (``updates``, ``landings``).
"""

from __future__ import annotations

import html
import re
import shutil
import tempfile
import time
from typing import NamedTuple

from hil.extras import available
from hil.watch.page import CLOCK_SOURCE

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
DRIVER_NAMES = ("chromedriver",)
# Chromium as root in a closed network: no sandbox, no GPU, none of its background traffic.
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage")
WINDOW = (1400, 1500)

_SOURCES_JS = f"""
const doc = Bokeh.documents[0];
if (doc === undefined) return null;
const sources = [];  // what the plots draw
let clock = null;
for (const m of doc.all_models) {{
  if (m.name === "{CLOCK_SOURCE}") clock = m;
  else if (m.data !== undefined && m.data.t !== undefined) sources.push(m);
}}
// per plotted line (a column beside t), how many points it has (NaN: a break, not a point)
const points = () => sources.flatMap(s => Object.keys(s.data).filter(k => k !== "t").map(k => {{
  let n = 0;
  for (const v of s.data[k]) if (Number.isFinite(v)) n++;
  return n;
}}));
"""
_PROBE_JS = _SOURCES_JS + """
const now = () => (performance.timeOrigin + performance.now()) / 1000;
window.__updates = [];
clock.streaming.connect(() => {
  const t = clock.data.t;
  window.__updates.push([now(), t[t.length - 1]]);
});
window.__landings = [];
sources.forEach((s, i) => s.streaming.connect(() => {
  const t = s.data.t;
  window.__landings.push([now(), i, t[t.length - 1]]);
}));
return points().length;
"""


class Update(NamedTuple):
    wall_s: float  # the browser's clock (epoch seconds) when an update landed
    newest_t: float  # the newest frame's t it brought (s, the page's axis)


class Landing(NamedTuple):
    wall_s: float  # the browser's clock (epoch seconds) when points landed in a plot's data
    source: int  # which of the page's plotted sources
    newest_t: float  # its newest t then (s, the page's axis)


def as_text(markup: str) -> str:
    """The page's HTML as text: one table row or paragraph per line, cells one space apart."""
    markup = re.sub(r"</(tr|p|h[1-6])>", "\n", markup)
    text = html.unescape(re.sub(r"<[^>]+>", " ", markup))
    return "\n".join(" ".join(line.split()) for line in text.splitlines() if line.strip())


def _which(names) -> str | None:
    return next((path for path in map(shutil.which, names) if path), None)


def missing() -> str | None:
    """Why no headless browser can run here, or None."""
    if not available("selenium"):
        return "selenium is not installed (pip install selenium; it comes with the [test] extra)"
    if _which(CHROMIUM_NAMES) is None:
        return "no Chromium on this machine (Debian: apt-get install chromium chromium-driver)"
    if _which(DRIVER_NAMES) is None:
        return "no chromedriver on this machine (Debian: apt-get install chromium-driver)"
    return None


# Every element matching a selector, in the document and in every shadow root below it (Bokeh
# renders its widgets in shadow DOM).
_DEEP_JS = """
function deep(root, sel, out) {
  for (const el of root.querySelectorAll('*')) {
    if (el.matches(sel)) { out.push(el); }
    if (el.shadowRoot) { deep(el.shadowRoot, sel, out); }
  }
  return out;
}
"""


class HeadlessChromium:
    """``with HeadlessChromium() as browser: browser.open(url) ...``; the browser quits at the
    end, whatever happened."""

    def __init__(self, window: tuple[int, int] = WINDOW):
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service

        chromium, driver = _which(CHROMIUM_NAMES), _which(DRIVER_NAMES)
        if chromium is None or driver is None:
            raise RuntimeError(missing())
        self._profile = tempfile.TemporaryDirectory(prefix="escooter-chromium-")
        options = Options()
        options.binary_location = chromium
        for flag in (*FLAGS, f"--user-data-dir={self._profile.name}",
                     f"--window-size={window[0]},{window[1]}"):
            options.add_argument(flag)
        self.driver = webdriver.Chrome(service=Service(driver), options=options)

    def __enter__(self) -> HeadlessChromium:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        try:
            self.driver.quit()
        finally:
            self._profile.cleanup()

    def open(self, url: str, timeout_s: float = 30.0) -> int:
        """Load the page and wait until its Bokeh document is there; returns its lines."""
        self.driver.get(url)
        deadline = time.monotonic() + timeout_s
        while (n := self.driver.execute_script(_SOURCES_JS + "return points().length;")) is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no Bokeh document at {url} after {timeout_s:g} s")
            time.sleep(0.1)
        return n

    def line_lengths(self) -> list[int]:
        """How many points each line of the page holds now."""
        return self.driver.execute_script(_SOURCES_JS + "return points();")

    def newest_t(self) -> float | None:
        """The newest t the plots hold (s, the page's axis), or None before any."""
        return self.driver.execute_script(
            _SOURCES_JS + "const ts = sources.flatMap(s => s.data.t.length ? "
            "[s.data.t[s.data.t.length - 1]] : []); return ts.length ? Math.max(...ts) : null;")

    def text(self) -> str:
        """The text of the page's Div models as the browser holds them (its tables; Bokeh
        renders them in shadow DOM, out of selenium's reach), tags removed, cells separated by
        single spaces, one table row or paragraph per line."""
        return as_text(self.driver.execute_script(
            "const out = []; for (const m of Bokeh.documents[0].all_models) "
            "if (typeof m.text === 'string') out.push(m.text); return out.join('\\n');"))

    def install_probe(self) -> int:
        return self.driver.execute_script(_PROBE_JS)

    def landings(self) -> list[Landing]:
        rows = self.driver.execute_script("return window.__landings || [];")
        return [Landing(float(w), int(i), float(t)) for w, i, t in rows if t is not None]

    def updates(self) -> list[Update]:
        rows = self.driver.execute_script("return window.__updates || [];")
        return [Update(float(w), float(t)) for w, t in rows if t is not None]

    def clock_offset_s(self) -> float:
        """The browser's clock minus this process's (time.time), measured now."""
        before = time.time()
        browser = self.driver.execute_script("return (performance.timeOrigin + performance.now()) / 1000;")
        after = time.time()
        return float(browser) - 0.5 * (before + after)

    def click(self, label: str) -> float:
        """Click the page's button labelled ``label`` as a user does (a DOM click, through the
        widgets' shadow roots); returns when it was clicked, on the browser's clock (s since the
        epoch). KeyError when the page has no such button."""
        at = self.driver.execute_script(_DEEP_JS + """
            const b = deep(document, 'button', []).find(e => e.textContent.trim() === arguments[0]);
            if (!b) { return null; }
            const at = (performance.timeOrigin + performance.now()) / 1000;
            b.click();
            return at;""", label)
        if at is None:
            raise KeyError(f"no button {label!r} on the page")
        return float(at)

    def set_value(self, name: str, value) -> None:
        """Set the value of the page's widget named ``name`` (a slider, a text field), as a
        user's drag or typing does: the change goes to the server."""
        found = self.driver.execute_script(
            "const m = Bokeh.documents[0].get_model_by_name(arguments[0]);"
            "if (!m) { return false; } m.value = arguments[1]; return true;", name, value)
        if not found:
            raise KeyError(f"no widget {name!r} on the page")

    def screenshot(self, path) -> None:
        self.driver.save_screenshot(str(path))
