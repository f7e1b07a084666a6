"""The report in a real browser (Debian's chromium, headless, via Playwright), served by
``finevla_pipeline.report.serve`` on 127.0.0.1: every section is there, every image loads,
no console error; a full-page screenshot goes to test-artifacts/report.png."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from report_fixture import add_training_run, build_data_root

from finevla_pipeline.report.collect import collect
from finevla_pipeline.report.render import write_report
from finevla_pipeline.report.serve import serve_in_thread

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
SECTIONS = ("data", "dedupe", "mixtures", "steerability", "bench")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.is_file(),
                       reason="needs Debian's chromium at /usr/bin/chromium "
                              "(apt-get install -y chromium); no browser is downloaded"),
]


def test_report_renders_in_chromium(tmp_path):
    from playwright.sync_api import sync_playwright

    root = build_data_root(tmp_path / "data")
    add_training_run(root, "fg_only", "flow", 1, 0.6, 0.7)  # a second trainer seed
    write_report(collect(root, ["sim"]), root / "report")
    srv, url = serve_in_thread(root / "report")
    os.environ.setdefault("PLAYWRIGHT_BROWSERS_PATH", "0")
    problems: list[str] = []
    requests: list[str] = []
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS,
                                         headless=True)
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("console", lambda m: m.type == "error" and problems.append(m.text))
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.on("request", lambda r: requests.append(r.url))
            page.goto(url, wait_until="load")
            for sid in SECTIONS:
                text = page.locator(f"section#{sid}").inner_text()
                assert "not materialized" not in text.lower() and "No " not in text[:60], sid
            n_img = page.locator("img").count()
            broken = page.evaluate("() => [...document.images].filter(i => !i.complete || "
                                   "i.naturalWidth === 0).map(i => i.alt)")
            cells = page.locator("section#steerability table.steer tr").count()
            head = page.locator("section#steerability table.steer tr").first.inner_text()
            decided = page.locator("table.steer td.decided").all_inner_texts()
            per_factor = page.locator("section#steerability table.factors tr").count()
            metrics = page.locator("section#mixtures tr[data-metric]").evaluate_all(
                "rows => rows.map(r => r.dataset.metric)")
            seed_rows = page.locator("section#mixtures table.seeds tr").all_inner_texts()
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "report.png"), full_page=True)
            browser.close()
    finally:
        srv.shutdown()
    assert not problems, problems
    assert n_img >= 10 and not broken, broken
    assert cells == 13  # header + 3 ratios x 2 heads x 2 instruction modes
    # S among decided trials beside plain S, with an interval, in both tables and the targets
    assert "S [95%]" in head and "S decided [95%]" in head
    assert len(decided) == 12 and all("[" in c and "," in c for c in decided), decided
    assert per_factor == 13
    assert metrics.count("S") == 2 and metrics.count("S_decided") == 4  # 2 heads x (zero, diff)
    assert all(u.startswith(("http://127.0.0.1:", "data:")) for u in requests)
    # the training-run table: header, the two runs of fg_only / flow, their mean [range]
    assert len(seed_rows) == 4 and "fg_only / flow" in seed_rows[1], seed_rows
    assert "mean [range]" in seed_rows[3]
