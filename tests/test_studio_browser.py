"""End-to-end: the studio page in a real headless Chromium (Debian's ``chromium`` package driven by
Playwright through ``executable_path``; no browser download). Skipped, with the reason, when
Playwright or /usr/bin/chromium is missing. Screenshots go to the test's temporary folder, or to
the folder named by DMPKIT_SCREENSHOTS (``make docs`` sets docs/studio)."""

import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
SHOTS_ENV = os.environ.get("DMPKIT_SCREENSHOTS")  # the screenshots of the docs, on request

pytest.importorskip("fastapi")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
if not CHROMIUM.exists():
    print(f"test_studio_browser: skipped, {CHROMIUM} is absent (apt-get install chromium)")
    pytest.skip(f"{CHROMIUM} is absent (Debian package chromium)", allow_module_level=True)

import uvicorn  # noqa: E402
from PIL import Image  # noqa: E402

import dmpkit  # noqa: E402
from dmpkit.memory import Library  # noqa: E402
from dmpkit.studio.app import create_app, listening_socket  # noqa: E402


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return tmp_path_factory.mktemp("library") / "motions.db"


@pytest.fixture(scope="module")
def server(tmp_path_factory, library):
    folder = tmp_path_factory.mktemp("studio")
    sock = listening_socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    app = create_app(folder, library=library)
    srv = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    th = threading.Thread(target=srv.run, kwargs={"sockets": [sock]}, daemon=True)
    th.start()
    for _ in range(100):
        if srv.started:
            break
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    srv.should_exit = True
    th.join(5)


@pytest.fixture(scope="module")
def page(server):
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox"])
        pg = browser.new_page(viewport={"width": 1000, "height": 700}, accept_downloads=True)
        pg.goto(server + "/")
        pg.wait_for_load_state("load")
        # speed is measured in bench/studio.py; printed here for the record
        nav = pg.evaluate("performance.getEntriesByType('navigation')[0].loadEventEnd")
        print(f"test_studio_browser: page load {nav:.0f} ms (navigation timing, cold browser)")
        pg.wait_for_function("document.body.classList.contains('library')")
        yield pg
        browser.close()


def _world_to_screen(page, x, y):
    return page.evaluate(
        """([x, y]) => { const s = document.getElementById('cv'); const p = s.createSVGPoint();
        p.x = x; p.y = -y; const q = p.matrixTransform(s.getScreenCTM()); return [q.x, q.y]; }""",
        [x, y],
    )


def _path_points(page, pid):
    d = page.get_attribute(f"#{pid}", "d") or ""
    pts = [tuple(map(float, s.split(","))) for s in d.lstrip("M").split("L") if s]
    return np.array(pts)


def _pixel(x, y, size=640):
    """World coordinates of the figure (viewBox -1.6..1.6, y up) -> PNG pixel."""
    return (x + 1.6) / 3.2 * size, (1.6 - y) / 3.2 * size


def test_end_to_end(page, server, library, tmp_path):
    shots = Path(SHOTS_ENV) if SHOTS_ENV else tmp_path / "screenshots"
    shots.mkdir(parents=True, exist_ok=True)
    # draw: R, a stroke with the mouse, S
    page.keyboard.press("r")
    th = np.linspace(0, 1, 60)
    stroke = np.c_[np.cos(np.pi * th) * 0.9, np.sin(np.pi * th) * 0.6]
    x, y = _world_to_screen(page, *stroke[0])
    page.mouse.move(x, y)
    page.mouse.down()
    for p in stroke[1:]:
        page.mouse.move(*_world_to_screen(page, *p))
        page.wait_for_timeout(8)
    page.mouse.up()
    page.keyboard.press("s")
    page.wait_for_function("document.getElementById('fit').getAttribute('d')")
    fit = _path_points(page, "fit")
    assert len(fit) > 50 and np.linalg.norm(fit[0] - stroke[0]) < 0.05
    page.screenshot(path=str(shots / "fitted.png"))
    # drag the goal; the rollout ends there
    gx, gy = _world_to_screen(page, *fit[-1])
    target = (-0.6, -0.4)
    page.mouse.move(gx, gy)
    page.mouse.down()
    page.mouse.move(*_world_to_screen(page, *target), steps=5)
    page.mouse.up()
    page.wait_for_function("!pending && !again")
    page.wait_for_timeout(100)
    fit = _path_points(page, "fit")
    assert np.linalg.norm(fit[-1] - target) < 0.05
    # an obstacle on the path: the path keeps clear of it
    page.click("#bObs")
    page.wait_for_timeout(100)
    page.wait_for_function("!pending && !again")
    c = page.locator("#obstacles circle").first
    centre = np.array([float(c.get_attribute("cx")), float(c.get_attribute("cy"))])
    radius = float(c.get_attribute("r"))
    fit = _path_points(page, "fit")
    assert np.min(np.linalg.norm(fit - centre, axis=1)) > radius
    page.screenshot(path=str(shots / "obstacle.png"))
    # play on the arm
    page.click("#bPlay")
    page.wait_for_timeout(500)
    assert page.get_attribute("#arm", "points")
    assert "deg" in page.text_content("#joints")
    page.screenshot(path=str(shots / "arm.png"))
    # download the model JSON and load it with dmpkit.load: the same rollout as the server's
    with page.expect_download() as dl:
        page.click("#bModel")
    path = tmp_path / "model.json"
    dl.value.save_as(path)
    dmp = dmpkit.load(path)
    model = page.evaluate("model")
    assert np.allclose(dmp.weights, np.array(model["weights"]), atol=1e-9)
    out = dmp.rollout()
    assert np.allclose(out.y[-1], model["defaults"]["goal"], atol=0.05)
    json.dumps(model)
    # the figure as PNG: a valid PNG of the figure's size, with the fitted curve drawn in it
    fit = _path_points(page, "fit")
    with page.expect_download() as dl:
        page.click("#bPng")
    png = shots / "figure.png"  # the exported figure, beside the screenshots
    dl.value.save_as(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = Image.open(png)
    assert img.format == "PNG" and img.size == (640, 640)
    rgb = np.asarray(img.convert("RGB")).astype(int)
    assert np.all(rgb[5, 5] == 255)  # white background
    orange = np.abs(rgb - np.array([221, 102, 34])).sum(axis=2) < 90  # the fitted curve's colour
    hits = 0
    for x, y in fit[:: max(1, len(fit) // 60)]:
        px, py = (int(round(v)) for v in _pixel(x, y))
        hits += orange[max(py - 2, 0) : py + 3, max(px - 2, 0) : px + 3].any()
    assert hits >= 0.8 * len(fit[:: max(1, len(fit) // 60)])
    assert orange.sum() < 0.05 * orange.size  # a curve, not a filled area
    # save into the motion library with tags, clear, open it again
    page.fill("#name", "browser_reach")
    page.fill("#tags", "browser, reach")
    page.click("#bSave")
    page.wait_for_function("document.getElementById('msg').textContent.startsWith('saved')")
    assert "browser_reach@1" in page.text_content("#msg")
    entries = Library(library).list()
    assert [(e.name, sorted(e.tags)) for e in entries] == [("browser_reach", ["browser", "reach"])]
    assert "browser_reach@1" in page.text_content("#entries")
    page.keyboard.press("d")
    assert not page.get_attribute("#fit", "d")
    page.select_option("#entries", index=0)
    page.click("#bOpen")
    page.wait_for_function("document.getElementById('fit').getAttribute('d')")
    page.wait_for_function("!pending && !again")
    opened = _path_points(page, "fit")
    saved = Library(library).get("browser_reach")
    assert np.linalg.norm(opened[-1] - saved.goal) < 0.05
    assert np.linalg.norm(opened[0] - saved.start) < 0.05
    # the opened model downloads as a file dmpkit.load reads (no recording to refit)
    with page.expect_download() as dl:
        page.click("#bModel")
    path = tmp_path / "opened.json"
    dl.value.save_as(path)
    assert np.allclose(dmpkit.load(path).weights, saved.weights, atol=1e-12)
