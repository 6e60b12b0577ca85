"""The live page in a real browser: Debian's Chromium driven by Playwright.

Nothing is downloaded at run time: Playwright drives the system Chromium
(``apt-get install -y chromium``) through ``executable_path``. The test is skipped, saying
why, when Playwright, the serve extra or Chromium is missing. Set ``LIVE_SCREENSHOT_DIR`` to
keep the page's screenshot (docs/figures/live/ is made this way).
"""

from __future__ import annotations

import os
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="the serve extra is not installed: pip install .[serve]")
pytest.importorskip("uvicorn", reason="the serve extra is not installed: pip install .[serve]")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")

CHROMIUM = next(
    (p for p in map(shutil.which, ("chromium", "chromium-browser")) if p is not None), None
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no system Chromium (apt-get install -y chromium)"
)

CLIP_SECONDS = 4.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tiny_agent_session):
    import uvicorn

    from personalize.server import create_app

    port = _free_port()
    config = uvicorn.Config(
        create_app(tiny_agent_session), host="127.0.0.1", port=port, log_level="warning"
    )
    srv = uvicorn.Server(config)
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not srv.started:
        if time.monotonic() > deadline or not thread.is_alive():
            pytest.fail("the server did not start")
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    srv.should_exit = True
    thread.join(timeout=10)


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM,
            headless=True,
            args=[
                "--no-sandbox",  # CI runs as root
                "--autoplay-policy=no-user-gesture-required",
                "--use-fake-ui-for-media-stream",
                "--use-fake-device-for-media-stream",
            ],
        )
        yield b
        b.close()


def _canvas_signature(page) -> list[int]:
    """Sum of each colour channel over the canvas (changes when anything is drawn)."""
    return page.evaluate(
        """() => { const c = document.getElementById('stage');
                   const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                   const s = [0, 0, 0]; for (let i = 0; i < d.length; i += 4) {
                     s[0] += d[i]; s[1] += d[i + 1]; s[2] += d[i + 2]; } return s; }"""
    )


def test_page_streams_a_recording_and_draws_the_skeleton(server, browser, tiny_corpus, tmp_path):
    import soundfile as sf

    wave = tiny_corpus.targets[0].synthesize("test", 0, features=False).wave
    wav = tmp_path / "speech.wav"
    sf.write(wav, wave[: int(CLIP_SECONDS * 16_000)], 16_000, subtype="PCM_16")
    page = browser.new_page(viewport={"width": 900, "height": 800})
    console = []
    page.on("console", lambda m: console.append(m.text))
    page.goto(server + "/")
    page.wait_for_function("document.querySelectorAll('#speaker option').length > 0")
    before = _canvas_signature(page)
    page.set_input_files("#file", str(wav))
    page.click("#play")
    page.wait_for_function("window.live.frames > 15 && window.live.drawn > 5", timeout=60_000)
    middle = _canvas_signature(page)
    page.wait_for_function("window.live.done", timeout=60_000)
    live = page.evaluate("window.live")
    assert live["errors"] == [], (live["errors"], console)
    assert live["frames"] == round(CLIP_SECONDS * 15)
    assert middle != before  # the skeleton was drawn over the idle canvas
    assert 0 < live["lookaheadMs"] <= 100
    assert isinstance(live["latencyMs"], (int, float)) and live["latencyMs"] > 0
    assert page.inner_text("#latency-ms").endswith("ms")
    assert page.inner_text("#lookahead-ms").endswith("ms")
    shot = tmp_path / "live-page.png"
    page.screenshot(path=str(shot))
    if os.environ.get("LIVE_SCREENSHOT_DIR"):
        target = Path(os.environ["LIVE_SCREENSHOT_DIR"])
        target.mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, target / "live-page.png")
    page.close()


def test_page_streams_the_microphone(server, browser):
    """Chromium's fake capture device (a beep) stands in for a microphone."""
    page = browser.new_page()
    page.goto(server + "/")
    page.wait_for_function("document.querySelectorAll('#speaker option').length > 0")
    before = _canvas_signature(page)
    page.click("#mic")
    page.wait_for_function("window.live.frames > 20 && window.live.drawn > 5", timeout=60_000)
    live = page.evaluate("window.live")
    assert live["errors"] == []
    assert _canvas_signature(page) != before
    assert live["latencyMs"] is not None and np.isfinite(live["latencyMs"])
    page.click("#stop")
    page.close()
