"""The live view's page in a real browser: Debian's headless Chromium driven by Playwright.
It drags the mouse over the frame and checks that a new, different frame arrives and that the
overlay's numbers update; a screenshot is kept (tests/artifacts/view.png, or $RTBENCH_ARTIFACTS).
A real backend renders: numba on the sphere."""

import os
import shutil
from pathlib import Path

import pytest

pytest.importorskip("aiohttp")
sync_api = pytest.importorskip("playwright.sync_api", reason="needs the Python package playwright")

CHROMIUM = next((p for p in (os.environ.get("RTBENCH_CHROMIUM"), shutil.which("chromium"),
                             shutil.which("chromium-browser"), "/usr/bin/chromium") if p and Path(p).is_file()), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (Debian: apt-get install chromium)")

ARTIFACTS = Path(os.environ.get("RTBENCH_ARTIFACTS") or Path(__file__).parent / "artifacts")

# a checksum of the canvas's pixels, to tell frames apart
CANVAS_SUM = """() => {
  const c = document.getElementById('view');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let s = 0;
  for (let i = 0; i < d.length; i += 7) s = (s * 31 + d[i]) % 1000000007;
  return s;
}"""


@pytest.fixture(scope="module")
def live():
    from rtbench.core.scenes import sphere
    from rtbench.view.render import Renderer
    from rtbench.view.server import Background, LiveView, ViewServer

    r = Renderer(sphere(), "sphere", ["numba"])
    view = LiveView(r, 320, 240, "numba", resolutions=("160x120",))
    try:
        with Background(ViewServer(view, "127.0.0.1", 0)) as srv:
            yield srv
    finally:
        r.close()


def _text(page, sel):
    return page.locator(sel).text_content()


def test_page_drag_gives_a_new_frame_and_the_overlay_updates(live):
    with sync_api.sync_playwright() as pw:
        try:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                                         args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"])
        except Exception as e:  # noqa: BLE001  a Chromium that cannot start here (not the page's fault)
            pytest.skip(f"Chromium at {CHROMIUM} does not start: {str(e).splitlines()[0][:200]}")
        try:
            page = browser.new_page(viewport={"width": 900, "height": 600})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(live.url)
            # the first frame: drawn, the overlay filled
            page.wait_for_function("() => Number(document.getElementById('view').dataset.drawn || 0) >= 1",
                                   timeout=60_000)
            assert _text(page, "#scene") == "sphere" and _text(page, "#size") == "320x240"
            first_sum = page.evaluate(CANVAS_SUM)
            frames0 = int(_text(page, "#frames"))
            assert _text(page, "#render") != "-" and float(_text(page, "#encode")) >= 0
            assert page.locator("#backend option").all_text_contents() == ["numba"]
            assert page.locator("#resolution option").all_text_contents() == ["160x120", "320x240"]

            # drag across the frame: orbit
            box = page.locator("#view").bounding_box()
            cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
            page.mouse.move(cx, cy)
            page.mouse.down()
            for i in range(1, 11):
                page.mouse.move(cx + 12 * i, cy + 3 * i)
                page.wait_for_timeout(30)
            page.mouse.up()
            page.wait_for_function(f"() => Number(document.getElementById('frames').textContent) > {frames0}",
                                   timeout=60_000)
            page.wait_for_function("() => document.getElementById('latency').textContent !== '-'", timeout=60_000)
            page.wait_for_timeout(500)  # the last drag's frame
            moved_sum = page.evaluate(CANVAS_SUM)
            assert moved_sum != first_sum, "the drag must give a different frame"
            assert float(_text(page, "#latency")) > 0 and float(_text(page, "#transfer")) >= 0
            assert float(_text(page, "#render")) > 0
            fps = _text(page, "#fps")
            assert fps == "-" or float(fps) > 0

            # the wheel zooms, a key orbits, reset comes back; a resolution from the list
            n = int(_text(page, "#frames"))
            page.mouse.wheel(0, 400)
            page.wait_for_function(f"() => Number(document.getElementById('frames').textContent) > {n}")
            page.select_option("#resolution", "160x120")
            page.wait_for_function("() => document.getElementById('size').textContent === '160x120'")
            page.wait_for_function("() => document.getElementById('view').width === 160")
            page.select_option("#resolution", "320x240")
            page.wait_for_function("() => document.getElementById('size').textContent === '320x240'")
            page.click("#reset")
            page.wait_for_timeout(800)
            assert page.evaluate(CANVAS_SUM) == first_sum, "reset: the first view again"
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            page.keyboard.press("ArrowLeft")
            page.wait_for_timeout(600)
            page.screenshot(path=str(ARTIFACTS / "view.png"))
            assert not errors, errors
            assert live.view.counters.bad_messages == 0
        finally:
            browser.close()
