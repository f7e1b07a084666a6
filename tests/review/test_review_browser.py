"""A real browser (Debian's chromium, headless, via Playwright): log in, play the video, edit a
step, tick the verdicts, approve; the verified asset then contains the edit."""

from __future__ import annotations

import json
import os
from pathlib import Path

import dagster as dg
import polars as pl
import pytest

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.is_file(),
                       reason="needs Debian's chromium at /usr/bin/chromium "
                              "(apt-get install -y chromium); no browser is downloaded"),
]


def wait_js(page, expr: str, timeout_s: float = 20.0) -> None:
    """Poll ``expr`` with page.evaluate (wait_for_function evals strings, which the app's CSP
    rightly forbids)."""
    import time

    t0 = time.monotonic()
    while not page.evaluate(f"() => ({expr})"):
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out waiting for {expr}")
        page.wait_for_timeout(50)


def test_review_in_browser(server, dagster_home) -> None:
    from playwright.sync_api import expect, sync_playwright

    from finevla_pipeline.assets.common import FineVLAResource
    from finevla_pipeline.assets.review import review_queue, verified_annotations

    os.environ.setdefault("PLAYWRIGHT_BROWSERS_PATH", "0")
    edited = "Move the gripper straight down onto the red cube."
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1360, "height": 900})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server.url + "/next")
        assert page.url.endswith("/login")
        page.fill("#name", "alice")
        page.fill("#password", "alice-password")
        page.click("#login")
        page.wait_for_url(server.url + "/")
        expect(page.locator("#progress")).to_contain_text("0 / 3")
        page.goto(server.url + "/next")  # the largest cluster's representative comes first
        expect(page.locator("text=g1/0").first).to_be_visible()
        # the page takes the lease with its own POST (the GET took none)
        wait_js(page, "document.body.dataset.leased === '1'")
        assert next(i for i in server.store.queue(status=None)
                    if i.episode_id == "g1/0").lease_owner == "alice"
        video = page.locator("#video0")
        wait_js(page, "document.querySelector('#video0').readyState >= 2")
        # play: time advances inside the episode's window of the shared mp4
        page.click("#play")
        wait_js(page, "document.body.dataset.played === '1' && "
                      "document.querySelector('#video0').currentTime > 0.3")
        # seek with the slider (episode-relative), then stop at the episode end
        page.click("#play")  # pause
        page.eval_on_selector("#seek", "s => { s.value = '1.5'; "
                              "s.dispatchEvent(new Event('input')); }")
        wait_js(page, "Math.abs(document.querySelector('#video0').currentTime - 1.5) < 0.05")
        assert float(video.evaluate("v => v.dataset.to")) == pytest.approx(2.0)
        # edit a step
        step1 = page.locator("#steps textarea").first
        step1.fill(edited)
        expect(step1).to_have_class("changed")
        # tick the verdicts: all pass with shift+P, then dimension 5 (motion direction) fail
        page.locator("h3").first.click()
        page.keyboard.press("Shift+P")
        page.keyboard.press("5")
        page.keyboard.press("f")
        assert page.locator("input[name=verdict_motion_direction][value=fail]").is_checked()
        assert page.locator("input[name=verdict_temporal_order][value=pass]").is_checked()
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "review_item.png"), full_page=True)
        page.click("#approve")
        page.wait_for_url("**/items/*")
        assert errors == [], errors
        browser.close()
    it = next(i for i in server.store.queue(status=None) if i.episode_id == "g1/0")
    assert it.status == "approved" and it.decision == "corrected" and it.reviewer == "alice"
    res = FineVLAResource(config_path=str(server.env.config_path))
    assert dg.materialize([review_queue, verified_annotations], partition_key="g1",
                          resources={"finevla": res}, selection=[verified_annotations]).success
    df = pl.read_parquet(server.env.root.verified("g1"))
    row = df.filter(pl.col("episode_id") == "g1/0").row(0, named=True)
    assert json.loads(row["steps_json"])["Step1"] == edited
    assert row["verdict_motion_direction"] == "fail" and row["reviewer"] == "alice"
