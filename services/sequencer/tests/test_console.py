"""The operator console in a real browser: Debian's chromium driven by Playwright, against
the real stack (`rebartie serve`'s three processes on a Zenoh bus, API keys on).

An operator unlocks the page with a key, uploads a generated scan, watches it run, sees the
3D view draw (pixels on the viewer's canvas), skips a node and downloads the plan with the
skip in it; at phone and tablet widths the page fits and the same review works; without a
key nothing of the jobs shows. Chromium must be installed (scripts/system-deps.sh does it):
this test fails rather than skips without it, so that it cannot silently stop running.
"""

from __future__ import annotations

import json
import shutil
import time
from io import BytesIO

import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import Page, sync_playwright

from rebartie.sequencer.client import SequencerClient
from rebartie.sequencer.stack import LocalStack, ProcessSpec, default_processes, free_loopback_port
from rebartie.shared.scan_io import write_scan
from rebartie.shared.scene import SceneSpec, generate_scene

API_KEY = "console-test-key-0123456789"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--use-angle=swiftshader",  # WebGL on the CPU: no GPU on these machines
    "--enable-unsafe-swiftshader",
]
VIEWER_LOAD_MS = 150_000  # the viewer's 43 MB of wasm compiled on a busy 2-core CPU
JOB_MS = 120_000
WIDTHS = {"phone": (390, 844), "tablet": (820, 1180), "desktop": (1366, 900)}
PARAMS = {"n_samples": 2, "seed": 3}  # a few seconds a job on a busy CPU
# a 3D view drawing nothing shows the viewer's greys; the scene's bars, axes and path are
# coloured (about 15% of the view's middle here)
COLOUR_SPREAD = 25
DRAWN_SHARE = 0.02


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """The real stack with API keys, on free loopback ports; its URL."""
    root = tmp_path_factory.mktemp("console")
    http_port = free_loopback_port()
    args = ["--port", str(http_port), "--data-dir", str(root / "data")]
    *services, sequencer = default_processes(args, free_loopback_port())
    keyed = {**sequencer.env, "REBARTIE_API_KEYS": json.dumps([API_KEY])}
    local = LocalStack([*services, ProcessSpec(sequencer.name, sequencer.argv, keyed)], "")
    local.url = f"http://127.0.0.1:{http_port}"
    local.start()
    try:
        local.wait_ready(timeout_s=240.0)
        yield local.url
    finally:
        local.stop()


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """A generated 2 x 2 mesh (4 nodes) as a PLY file."""
    scene = generate_scene(SceneSpec(name="wall", seed=5, rows=2, columns=2, target_points=20_000))
    return write_scan(tmp_path_factory.mktemp("scans") / "wall-2x2.ply", scene.points)


@pytest.fixture(scope="module")
def planned(stack, scan) -> dict:
    """A succeeded job, submitted over the API."""
    client = SequencerClient(stack, timeout_s=30.0, api_key=API_KEY)
    job = client.submit(scan, PARAMS)
    list(client.events(job["id"]))
    body = client.job(job["id"])
    client.close()
    assert body["status"] == "succeeded", body
    return body


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.fail("chromium is not installed: run scripts/system-deps.sh (make setup)")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture
def open_page(browser, stack):
    """A fresh page (its own storage) at a named width, on the console."""
    contexts = []

    def open_at(width: str, path: str = "/") -> Page:
        w, h = WIDTHS[width]
        contexts.append(
            browser.new_context(viewport={"width": w, "height": h}, accept_downloads=True)
        )
        page = contexts[-1].new_page()
        page.goto(stack + path)
        return page

    yield open_at
    for context in contexts:
        context.close()


def unlock(page: Page) -> None:
    page.fill("#api-key", API_KEY)
    page.click("#key-form button[type=submit]")
    page.wait_for_selector("#jobs")


def drawn_share(page: Page) -> float:
    """The share of coloured pixels in the middle of the 3D view (not the side panels)."""
    viewer = page.locator("#viewer")
    frame = page.frame_locator("#viewer")
    frame.locator("body[data-loaded=true]").wait_for(state="attached", timeout=VIEWER_LOAD_MS)
    time.sleep(3.0)  # a few frames drawn
    image = np.asarray(Image.open(BytesIO(viewer.screenshot())).convert("RGB"), dtype=np.int16)
    h, w, _ = image.shape
    middle = image[h // 4 : 3 * h // 4, w // 8 : 5 * w // 8]
    spread = middle.max(axis=2) - middle.min(axis=2)  # colour, not grey
    return float(np.mean(spread > COLOUR_SPREAD))


def skip_and_download(page: Page, node: int, tmp_path) -> dict:
    """Skip `node`, save the review, download the JSON plan; the plan."""
    page.select_option(f"select[data-node='{node}']", "skip")
    page.click("#save-review")
    page.wait_for_selector("#review-message.ok")
    page.select_option("#plan-format", "json")
    with page.expect_download() as download:
        page.click("#download-plan")
    path = tmp_path / download.value.suggested_filename
    download.value.save_as(path)
    return json.loads(path.read_text())


def fits_width(page: Page) -> bool:
    return page.evaluate("document.scrollingElement.scrollWidth <= window.innerWidth + 1")


def test_without_a_key_nothing_of_the_jobs_shows(open_page, planned):
    page = open_page("desktop")
    page.wait_for_selector("#key-form")
    assert "API key is required" in page.inner_text("#key-form")
    page.fill("#api-key", "not-the-key-0123456789")
    page.click("#key-form button[type=submit]")
    page.wait_for_selector("#key-form >> text=not valid")
    page.goto(page.url.split("#")[0] + f"#/jobs/{planned['id']}")
    page.wait_for_selector("#key-form")
    shown = page.content()
    assert planned["id"] not in shown and planned["scan"]["name"] not in shown
    assert page.locator("#jobs, #job, #viewer").count() == 0


def test_an_operator_plans_a_scan_reviews_it_and_downloads_the_plan(open_page, scan, tmp_path):
    page = open_page("desktop")
    unlock(page)
    page.set_input_files("#scan-file", str(scan))
    page.click(".params summary")
    page.fill("input[name=n_samples]", str(PARAMS["n_samples"]))
    page.click("#upload-button")
    page.wait_for_selector("#job[data-status=running], #job[data-status=succeeded]")
    page.wait_for_selector("#job[data-status=succeeded]", timeout=JOB_MS)
    assert "4" in page.inner_text("#plan-summary")
    assert page.locator("#nodes tbody tr").count() == 4
    assert page.locator(".job-row[data-status=succeeded]").count() >= 1  # the list followed
    assert drawn_share(page) > DRAWN_SHARE, "the 3D view drew nothing"
    plan = skip_and_download(page, 1, tmp_path)
    assert [node["index"] for node in plan["nodes"]] == [0, 2, 3]
    assert [node["index"] for node in plan["skipped"]] == [1]
    # the saved review is in the recording: the view loads it again and draws
    assert "review=" in (page.get_attribute("#viewer", "src") or "")
    assert drawn_share(page) > DRAWN_SHARE, "the 3D view drew nothing after the review"
    page.screenshot(path=tmp_path / "console-desktop.png", full_page=True)


@pytest.mark.parametrize("width", ["phone", "tablet"])
def test_the_review_works_at_phone_and_tablet_widths(open_page, planned, width, tmp_path):
    page = open_page(width, f"/#/jobs/{planned['id']}")
    unlock_job = page.locator("#key-form")
    unlock_job.wait_for()
    page.fill("#api-key", API_KEY)
    page.click("#key-form button[type=submit]")
    page.wait_for_selector("#job[data-status=succeeded]")
    assert page.locator("#viewer").is_visible() and page.locator("#nodes").is_visible()
    assert fits_width(page), f"the page is wider than a {width}"
    assert drawn_share(page) > DRAWN_SHARE, "the 3D view drew nothing"
    plan = skip_and_download(page, 3, tmp_path)
    assert 3 in [node["index"] for node in plan["skipped"]]
    assert 3 not in [node["index"] for node in plan["nodes"]]
    page.screenshot(path=tmp_path / f"console-{width}.png", full_page=True)
