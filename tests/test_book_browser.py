"""The built book in headless Chromium, opened from disk with no network: math, widgets and 3D render.

Runs after the book is built (`make test` builds it first; marker `built_book`). Screenshots are
kept in _build/screenshots/ for a person to look at.
"""

from __future__ import annotations

import io
import shutil
from pathlib import Path

import numpy as np
import pytest
from playwright import sync_api

pytestmark = pytest.mark.built_book

ROOT = Path(__file__).resolve().parents[1]
HTML = ROOT / "_build" / "html"
SHOTS = ROOT / "_build" / "screenshots"
LOCAL_SCHEMES = ("file:", "data:", "about:", "blob:")
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run", "--disable-default-apps",
]
PAGE_TIMEOUT_MS = 60_000


def _pixels(png: bytes) -> np.ndarray:
    import matplotlib.image

    return matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]  # (H, W, 3) in [0, 1]


def _not_blank(png: bytes) -> tuple[float, float]:
    """(std of the pixels, fraction of pixels that are not the background colour)."""
    img = _pixels(png)
    background = np.median(img.reshape(-1, 3), axis=0)
    differs = np.abs(img - background).max(axis=-1) > 0.08
    return float(img.std()), float(differs.mean())


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium for every page of this module (Playwright allows one sync session)."""
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.fail("chromium is not installed: `make test` installs it (apt-get install chromium)")
    SHOTS.mkdir(parents=True, exist_ok=True)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS, headless=True)
        yield browser
        browser.close()


def _open(browser, url: str) -> tuple:
    """A new page at `url`, logging console messages, script errors and every request."""
    log = {"console": [], "page_errors": [], "view_errors": [], "remote": [], "failed": []}
    page = browser.new_page(viewport={"width": 1280, "height": 1000})
    page.on("console", lambda m: log["console"].append((m.type, m.text, m.location.get("url", ""))))
    page.on("pageerror", lambda e: _log_error(log, e))
    page.on("requestfailed", lambda r: log["failed"].append(r.url))
    page.on("request", lambda r: None if r.url.startswith(LOCAL_SCHEMES) else log["remote"].append(r.url))
    page.goto(url, wait_until="load", timeout=PAGE_TIMEOUT_MS)
    return page, log


def _log_error(log: dict, error) -> None:
    """Errors thrown inside an embedded vtk.js view (an about:srcdoc frame) are kept apart: with
    several WebGL views on one page vtk.js sometimes throws once in its first render pass and then
    draws normally, so those pages are judged by whether every view draws (see below)."""
    text = f"{error} | {getattr(error, 'stack', '') or ''}"[:700]
    log["view_errors" if "about:srcdoc" in text else "page_errors"].append(text)


def _built(path: Path) -> Path:
    if not path.exists():
        pytest.fail(f"{path} is missing: build the book first (`make book`)")
    return path


@pytest.fixture(scope="module")
def intro_page(browser):
    """The intro page, reached through the built index.html."""
    page, log = _open(browser, _built(HTML / "index.html").as_uri())
    page.wait_for_url("**/book/intro.html", timeout=PAGE_TIMEOUT_MS)
    page.wait_for_load_state("load")
    page.wait_for_selector("mjx-container svg", state="attached", timeout=PAGE_TIMEOUT_MS)
    page.wait_for_selector(".wof-subdivision-counter input", timeout=PAGE_TIMEOUT_MS)
    frame_el = page.wait_for_selector("iframe.wof-view-3d", timeout=PAGE_TIMEOUT_MS)
    frame = frame_el.content_frame()
    frame.wait_for_selector("canvas", state="attached", timeout=PAGE_TIMEOUT_MS)
    page.wait_for_timeout(2000)  # let vtk.js draw its first frame
    yield page, frame_el, frame, log
    # Last: a full-page capture re-lays the page out at its full height and back, which clears a
    # WebGL canvas that vtk.js does not redraw (its size is unchanged), so taken first it blanked
    # the 3D view whenever vtk.js had drawn within the 2 s above (measured: ink 0.199 -> 0.007).
    page.screenshot(path=str(SHOTS / "intro_full.png"), full_page=True)
    page.close()


def test_intro_page_needs_nothing_from_the_network(intro_page):
    *_, log = intro_page
    assert log["remote"] == [], f"the page asked for non-local URLs: {log['remote']}"
    assert log["failed"] == [], f"these requests failed (missing files?): {log['failed']}"


def test_intro_page_has_no_script_errors(intro_page):
    *_, log = intro_page
    assert log["page_errors"] == [], f"uncaught errors on the page: {log['page_errors']}"
    errors = [c for c in log["console"] if c[0] == "error"]
    assert errors == [], f"console errors (blocked or missing scripts?): {errors}"


def test_math_renders_as_svg(intro_page):
    page, *_ = intro_page
    display_math = page.locator("mjx-container[display='true']").first
    png = display_math.screenshot(path=str(SHOTS / "intro_math.png"))
    box = display_math.bounding_box()
    assert box["width"] > 100 and box["height"] > 15, f"display equation too small: {box}"
    std, ink = _not_blank(png)
    assert ink > 0.02, f"the rendered equation is blank (ink fraction {ink:.3f})"


def test_3d_view_draws_the_mesh(intro_page):
    page, frame_el, frame, _ = intro_page
    size = frame.evaluate("() => { const c = document.querySelector('canvas');"
                          " return [c.width, c.height]; }")
    assert min(size) > 100, f"vtk.js canvas has size {size}"
    for _ in range(20):   # vtk.js draws its first frame when it is ready: allow it 10 s more
        png = frame_el.screenshot(path=str(SHOTS / "intro_3d.png"))
        std, ink = _not_blank(png)
        if ink > 0.05:
            break
        page.wait_for_timeout(500)
    assert ink > 0.05, f"the 3D view looks empty: {ink:.3f} of its pixels differ from the background"
    assert std > 0.05, f"the 3D view is nearly uniform (pixel std {std:.3f})"


def test_3d_view_rotates_when_dragged(intro_page):
    page, frame_el, _, _ = intro_page
    before = _pixels(frame_el.screenshot())
    box = frame_el.bounding_box()
    x0, y0 = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x0 + 15 * k, y0 + 4 * k)
    page.mouse.up()
    page.wait_for_timeout(500)
    after = _pixels(frame_el.screenshot(path=str(SHOTS / "intro_3d_rotated.png")))
    changed = float((np.abs(after - before).max(axis=-1) > 0.08).mean())
    assert changed > 0.02, f"dragging changed only {changed:.3%} of the view: not interactive?"


def test_widget_slider_updates_in_the_page(intro_page):
    page, *_ = intro_page
    counter = page.locator(".wof-subdivision-counter")
    assert "level 4: V = 2562, E = 7680, F = 5120" in counter.inner_text()
    slider = counter.locator("input")
    slider.fill("6")  # range inputs take fill() as a value change
    slider.dispatch_event("input")
    assert "level 6: V = 40962, E = 122880, F = 81920" in counter.inner_text()


@pytest.fixture(scope="module")
def synth_page(browser):
    """The "Synthetic CCTA" chapter with its slice viewer, opened from disk."""
    page, log = _open(browser, _built(HTML / "book" / "01_synthetic_ccta.html").as_uri())
    page.wait_for_selector(".wof-slice-viewer canvas", timeout=PAGE_TIMEOUT_MS)
    page.wait_for_selector("iframe.wof-view-3d", timeout=PAGE_TIMEOUT_MS)
    page.wait_for_timeout(1500)
    page.screenshot(path=str(SHOTS / "synth_full.png"), full_page=True)
    yield page, log
    page.close()


def test_synth_chapter_loads_offline_without_errors(synth_page):
    _, log = synth_page
    assert log["remote"] == [] and log["failed"] == [], (log["remote"], log["failed"])
    assert log["page_errors"] == [], log["page_errors"]
    assert [c for c in log["console"] if c[0] == "error"] == []


def test_slice_viewer_draws_and_follows_its_sliders(synth_page):
    page, _ = synth_page
    viewer = page.locator(".wof-slice-viewer").first
    canvas = viewer.locator("canvas")
    before = canvas.screenshot(path=str(SHOTS / "synth_slices.png"))
    std, ink = _not_blank(before)
    assert std > 0.05 and ink > 0.2, f"slice looks empty (std {std:.3f}, ink {ink:.3f})"
    slider = viewer.locator("input[type=range]").first          # the slice index
    slider.fill("5")
    slider.dispatch_event("input")
    after = canvas.screenshot(path=str(SHOTS / "synth_slices_moved.png"))
    assert "slice 5 of" in viewer.inner_text()
    assert np.abs(_pixels(after) - _pixels(before)).max() > 0.1, "moving the slider did not redraw"


def test_priors_level_slider_flips_pictures_offline(browser):
    page, log = _open(browser, _built(HTML / "book" / "02_priors.html").as_uri())
    slider_box = page.locator(".wof-image-slider").first
    slider_box.wait_for(timeout=PAGE_TIMEOUT_MS)
    img = slider_box.locator("img")
    before = img.get_attribute("src")
    assert before.startswith("data:image/png;base64,") and len(before) > 5000
    slider = slider_box.locator("input")
    slider.fill("4")
    slider.dispatch_event("input")
    assert "level 4: 2562 vertices" in slider_box.inner_text()
    assert img.get_attribute("src") != before
    page.screenshot(path=str(SHOTS / "priors_full.png"), full_page=True)
    page.close()
    assert log["remote"] == [] and log["failed"] == [] and log["page_errors"] == []


def test_ray_casting_chapter_renders_its_3d_views(browser):
    page, log = _open(browser, _built(HTML / "book" / "03_ray_casting.html").as_uri())
    frames = page.locator("iframe.wof-view-3d")
    frames.first.wait_for(timeout=PAGE_TIMEOUT_MS)
    page.wait_for_timeout(1500)
    assert frames.count() >= 3
    for i in range(frames.count()):
        frames.nth(i).scroll_into_view_if_needed()
        page.wait_for_timeout(500)
        std, ink = _not_blank(frames.nth(i).screenshot(path=str(SHOTS / f"raycast_3d_{i}.png")))
        assert ink > 0.05, f"3D view {i} is empty (ink {ink:.3f}); vtk.js errors: {log['view_errors']}"
    page.screenshot(path=str(SHOTS / "raycast_full.png"), full_page=True)
    page.close()
    assert log["remote"] == [] and log["failed"] == [] and log["page_errors"] == []


@pytest.mark.parametrize("chapter", ["04_ray_encoders", "05_message_passing",
                                     "06_gauge_equivariance", "07_multiresolution",
                                     "08_spherical_mae", "09_measuring", "10_one_shot_pericardium",
                                     "11_one_shot_lv_myo", "12_your_own_data", "13_one_shot_lumen"])
def test_network_chapters_load_offline_and_draw_their_views(browser, chapter):
    page, log = _open(browser, _built(HTML / "book" / f"{chapter}.html").as_uri())
    page.wait_for_load_state("load")
    page.wait_for_timeout(1500)
    frames = page.locator("iframe.wof-view-3d")
    for i in range(frames.count()):
        frames.nth(i).scroll_into_view_if_needed()
        page.wait_for_timeout(500)
        std, ink = _not_blank(frames.nth(i).screenshot(path=str(SHOTS / f"{chapter}_3d_{i}.png")))
        assert ink > 0.05, f"{chapter}: 3D view {i} is empty (ink {ink:.3f}); vtk.js errors: {log['view_errors']}"
    sliders = page.locator(".wof-image-slider img")
    for i in range(sliders.count()):
        assert sliders.nth(i).get_attribute("src").startswith("data:image/png;base64,")
        assert sliders.nth(i).get_attribute("alt"), f"{chapter}: image slider {i} has no alt text"
    page.screenshot(path=str(SHOTS / f"{chapter}_full.png"), full_page=True)
    page.close()
    assert log["remote"] == [] and log["failed"] == [] and log["page_errors"] == []


def test_triangle_widget_follows_a_drag_offline(browser):
    """Chapter "Measuring a segmentation": dragging a corner changes the quality read-out in the page."""
    page, log = _open(browser, _built(HTML / "book" / "09_measuring.html").as_uri())
    page.wait_for_selector(".wof-triangle svg circle", timeout=PAGE_TIMEOUT_MS)
    widget = page.locator(".wof-triangle")
    widget.scroll_into_view_if_needed()
    before = widget.locator("pre").inner_text()
    assert "minimum angle" in before and "aspect ratio" in before
    corner = widget.locator("circle").nth(2).bounding_box()
    page.mouse.move(corner["x"] + corner["width"] / 2, corner["y"] + corner["height"] / 2)
    page.mouse.down()
    page.mouse.move(corner["x"] + 140, corner["y"] + 150, steps=8)     # flatten the triangle
    page.mouse.up()
    after = widget.locator("pre").inner_text()
    page.close()
    assert after != before, f"the read-out did not follow the drag: {before!r}"
    angle = lambda text: float(text.split("minimum angle ")[1].split(" deg")[0])
    assert angle(after) < angle(before)
    assert log["remote"] == [] and log["page_errors"] == []


@pytest.mark.parametrize("page_name, must_show", [
    ("chapters", "wof_teach"), ("api", "RayCaster"), ("glossary", "parallel transport"),
    ("bibliography", "masked autoencoders are scalable vision learners")])
def test_reference_pages_load_offline_with_their_content(browser, page_name, must_show):
    page, log = _open(browser, _built(HTML / "book" / "reference" / f"{page_name}.html").as_uri())
    page.wait_for_load_state("load")
    text = page.inner_text("main")
    assert must_show.lower() in text.lower(), f"reference/{page_name}: {must_show!r} not on the page"
    if page_name == "api":    # docstrings shown as written: no reST error boxes in the page
        assert page.locator(".system-message").count() == 0
        assert page.locator("dl.py.function").count() > 50
    if page_name == "chapters":
        assert page.locator("table td").count() >= 30
    page.screenshot(path=str(SHOTS / f"reference_{page_name}.png"), full_page=False)
    page.close()
    assert log["remote"] == [] and log["failed"] == [] and log["page_errors"] == []


def test_a_chapter_citation_links_to_the_bibliography(browser):
    page, log = _open(browser, _built(HTML / "book" / "08_spherical_mae.html").as_uri())
    page.wait_for_load_state("load")
    cite = page.locator("span.bibtex-citation").first          # He et al. [2022], linked
    assert cite.inner_text().startswith("He") and "2022" in cite.inner_text()
    assert "Masked autoencoders" in cite.locator("a[href*='bibliography.html#']").get_attribute("title")
    page.close()


def _built_pages() -> list[str]:
    """Every page of the built book, relative to _build/html (empty before a build: the test
    below then fails on the missing book)."""
    return sorted(str(p.relative_to(HTML)) for p in HTML.glob("**/*.html")
                  if not any(part.startswith("_") for part in p.relative_to(HTML).parts))


# Prose (outside code and outputs) whose text still looks like markdown table syntax.
_RAW_TABLE_JS = """() => [...document.querySelectorAll('main p, main li')]
    .map(e => e.innerText).filter(t => /\\|\\s*:?-{3,}/.test(t) || /^\\s*\\|.*\\|\\s*$/m.test(t))"""
# Math that MathJax has not typeset (jupyter-book wraps every formula in a .math element).
_UNTYPESET_JS = "() => [...document.querySelectorAll('.math')].filter(e => !e.querySelector('mjx-container')).length"


@pytest.mark.parametrize("page_name", _built_pages() or ["book/intro.html"])
def test_every_built_page_loads_offline_with_math_and_tables_rendered(browser, page_name):
    """Issue 15: every page from disk: nothing requested off the machine (favicons included), no
    script or console errors, every formula typeset, no markdown table left as raw pipes."""
    page, log = _open(browser, _built(HTML / page_name).as_uri())
    page.wait_for_load_state("load")
    if page.locator(".math").count():
        page.wait_for_function(f"() => ({_UNTYPESET_JS})() === 0", timeout=PAGE_TIMEOUT_MS)
    raw_tables = page.evaluate(_RAW_TABLE_JS)
    page.wait_for_timeout(300)
    page.close()
    assert log["remote"] == [] and log["failed"] == [], (page_name, log["remote"], log["failed"])
    assert log["page_errors"] == [], (page_name, log["page_errors"])
    assert [c for c in log["console"] if c[0] == "error"] == [], (page_name, log["console"])
    assert raw_tables == [], f"{page_name}: markdown tables not rendered as tables: {raw_tables[:3]}"
