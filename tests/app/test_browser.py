"""End to end in a real browser: Debian's Chromium driven by Playwright, the server on a
free local port with the tiny model. Upload a photo, wait for the result, check that the
3D canvas is not blank, that switching maps works, and that the zip holds the maps.
Screenshots are kept in test-artifacts/web/.

Skips (saying why) where no Chromium is installed, except under CI (CI=1), where a missing
browser fails: .ci/run installs Debian's chromium.
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "test-artifacts" / "web"
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "chrome")


def find_chromium() -> str | None:
    env = os.environ.get("CONTROLMAT_CHROMIUM")
    if env and Path(env).is_file():
        return env
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="module")
def chromium() -> str:
    path = find_chromium()
    if path is None:
        msg = "no Chromium found (install Debian's `chromium`, or set CONTROLMAT_CHROMIUM)"
        if os.environ.get("CI"):
            pytest.fail(f"under CI the browser test must run: {msg}")
        pytest.skip(msg)
    pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    import uvicorn

    from controlmat.app.server import create_app
    from controlmat.models.bundle import build_bundle, save_bundle

    root = tmp_path_factory.mktemp("web")
    save_bundle(build_bundle("tiny", seed=0), root / "model")
    port = free_port()
    srv = uvicorn.Server(uvicorn.Config(create_app(root / "data", model_dir=root / "model"), host="127.0.0.1",
                                       port=port, log_level="warning"))
    t = threading.Thread(target=srv.run, daemon=True)
    t.start()
    for _ in range(200):
        if srv.started:
            break
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}", root
    srv.should_exit = True
    t.join(10)


def variance(png_bytes: bytes) -> float:
    a = np.asarray(Image.open(io.BytesIO(png_bytes)).convert("RGB"), dtype=np.float32) / 255
    return float(a.var())


def canvas_shot(page, path: Path) -> bytes:
    """A screenshot of the 3D canvas (by its box: software WebGL renders slowly, so the
    element never looks "stable" to Playwright's element screenshots)."""
    page.locator("#viewer").scroll_into_view_if_needed()
    box = page.locator("#viewer").bounding_box()
    return page.screenshot(path=str(path), clip=box)


def test_upload_capture_preview_switch_and_download(chromium, server, tmp_path):
    from playwright.sync_api import sync_playwright

    url, _root = server
    from controlmat.app.server import three_dir

    if three_dir() is None:
        pytest.fail("three.js is missing: `make setup` runs `npm ci`, which installs it")
    photo = tmp_path / "bricks.png"
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:96, 0:96]
    img = np.stack([0.6 + 0.2 * np.sin(xx / 5), 0.3 + 0.1 * np.cos(yy / 7), 0.25 + 0.05 * rng.random((96, 96))], -1)
    Image.fromarray((img.clip(0, 1) * 255).astype(np.uint8)).save(photo)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, headless=True, args=[
            "--no-sandbox", "--disable-background-networking", "--disable-component-update",
            "--disable-default-apps", "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--ignore-gpu-blocklist"])
        page = browser.new_page(viewport={"width": 1280, "height": 1000}, accept_downloads=True)
        errors: list[str] = []
        console: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: console.append(f"{m.type}: {m.text}"))
        page.goto(url)
        page.wait_for_selector("body[data-ready='1']", timeout=60_000)
        assert page.locator("#viewer-error").is_hidden(), page.locator("#viewer-error").inner_text()
        page.set_input_files("#photo", str(photo))
        page.select_option("#size", "256")
        page.fill("#steps", "2")
        page.fill("#seed", "1")
        page.click("#submit")
        page.wait_for_selector("#result:not([hidden])", timeout=300_000)
        try:
            page.wait_for_function("window.__controlmatViewer && window.__controlmatViewer.material.map !== null",
                                   timeout=60_000)
        except Exception:
            page.screenshot(path=str(ARTIFACTS / "page-failed.png"), full_page=True)
            raise AssertionError(f"the 3D preview never got its textures; page errors {errors}, console {console}") from None
        page.wait_for_timeout(1500)  # a few frames with the textures
        shot = canvas_shot(page, ARTIFACTS / "viewer.png")
        assert variance(shot) > 1e-3, "the 3D canvas is blank"
        page.screenshot(path=str(ARTIFACTS / "page.png"), full_page=True)
        # switching maps changes the image shown
        for name in ("normal", "roughness", "basecolor"):
            page.click(f"#map-buttons button[data-map='{name}']")
            page.wait_for_function(f"document.getElementById('map-view').src.endsWith('/{name}.png')", timeout=10_000)
            page.wait_for_function("document.getElementById('map-view').complete", timeout=10_000)
        page.locator("#map-view").screenshot(path=str(ARTIFACTS / "map-basecolor.png"))
        # shape and tiling controls re-render without errors
        page.select_option("#shape", "cube")
        page.fill("#tiling", "3")
        page.wait_for_timeout(500)
        cube = canvas_shot(page, ARTIFACTS / "viewer-cube.png")
        assert variance(cube) > 1e-3
        with page.expect_download() as dl:
            page.click("#dl-zip")
        dest = tmp_path / "material.zip"
        dl.value.save_as(dest)
        names = zipfile.ZipFile(dest).namelist()
        assert any("basecolor" in n for n in names) and any("roughness" in n for n in names), names
        # the history lists the job
        assert page.locator("#history li").count() >= 1
        # paint a mask over the photo, regenerate that region, see both results side by side
        page.select_option("#shape", "sphere")
        assert page.locator("#mask-box").is_visible() and page.locator("#regenerate").is_disabled()
        page.locator("#mask-canvas").scroll_into_view_if_needed()
        box = page.locator("#mask-canvas").bounding_box()
        page.mouse.move(box["x"] + box["width"] * 0.3, box["y"] + box["height"] * 0.3)
        page.mouse.down()
        page.mouse.move(box["x"] + box["width"] * 0.6, box["y"] + box["height"] * 0.5, steps=8)
        page.mouse.up()
        assert page.locator("#regenerate").is_enabled()
        page.locator("#mask-box").screenshot(path=str(ARTIFACTS / "mask-brush.png"))
        first = page.evaluate("document.getElementById('photo-view').src")
        page.click("#regenerate")
        page.wait_for_selector("#compare:not([hidden])", timeout=300_000)
        page.wait_for_function("['compare-before', 'compare-after'].every((id) => document.getElementById(id).complete "
                               "&& document.getElementById(id).naturalWidth > 0)", timeout=30_000)
        page.screenshot(path=str(ARTIFACTS / "regenerated.png"), full_page=True)
        assert page.evaluate("document.getElementById('photo-view').src") != first  # the new job's own copy
        browser.close()
    assert not errors, errors
    jobs = sorted((_root / "data" / "jobs").glob("*/job.json"), key=lambda p: p.stat().st_mtime)
    import json

    regen = json.loads(jobs[-1].read_text())
    assert regen["mask"] == "mask.png" and regen["source"] and regen["state"] == "done", regen
    meta = json.loads((jobs[-1].parent / "material_0" / "material.json").read_text())
    assert meta["generation"]["mask"]["file"] == "mask.png" and 0 < meta["generation"]["mask"]["share"] < 0.5
