"""The self-contained HTML page: golden file, no network reference, escaping, and a real headless
browser (Debian's Chromium driven by Playwright): no console errors, a click on a column header
sorts the table, the plots are visible.

The browser test fails, never skips, when the browser or Playwright is missing: CI installs both
(`.ci/run` installs Debian's `chromium`; Playwright's Python package is in the `dev` extra).
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

from o3bench.leaderboard.render import render
from test_layouts import rec, store_records

GOLDEN = Path(__file__).parent / "golden"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def page(**kw) -> str:
    return render(store_records(), "html", published=True, bootstrap={"reps": 200, "seed": 0}, **kw)


def without_images(text: str) -> str:
    """The page with each inline PNG's bytes replaced: the golden file pins the page, not
    matplotlib's rasteriser (the plots' bytes are checked to repeat exactly below)."""
    return re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "data:image/png;base64,PNG", text)


def test_page_matches_golden_file():
    text = without_images(page())
    path = GOLDEN / "store.html"
    if os.environ.get("O3BENCH_UPDATE_GOLDEN"):
        path.write_text(text)
    assert text == path.read_text(), "regenerate with O3BENCH_UPDATE_GOLDEN=1 if the change is intended"


def test_page_is_byte_identical_including_plots():
    first = page()
    assert first == page()
    assert first.count('src="data:image/png;base64,') >= 1


def test_page_references_nothing_outside_itself():
    text = page()
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)["']""", text)
    assert refs and all(r.startswith("data:") for r in refs), refs
    assert "http://" not in text and "https://" not in text and "@import" not in text and "url(" not in text


def test_markup_in_a_name_is_escaped():
    recs = [rec("<script>alert(1)</script>", "BallRun", 5.0, 1, 0.5, 0.2), rec("b&<i>", "BallRun", 5.0, 1, 0.4, 0.1)]
    text = render(recs, "html")
    assert "<script>alert" not in text and "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "<i>" not in text


def _chromium() -> str:
    path = os.environ.get("O3BENCH_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
    if not Path(path).exists():
        pytest.fail("no Chromium for the HTML page test: install Debian's package (`apt-get install -y chromium`, "
                    "as .ci/run does) or set O3BENCH_CHROMIUM to a Chromium binary", pytrace=False)
    return path


def test_page_in_a_headless_browser(tmp_path):
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("Playwright's Python package is missing: pip install -e '.[dev]'", pytrace=False)
    html_path = tmp_path / "leaderboard.html"
    html_path.write_text(page())
    problems, requests = [], []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=_chromium(), args=CHROMIUM_ARGS)
        try:
            tab = browser.new_page()
            tab.on("console", lambda m: problems.append(f"{m.type}: {m.text}") if m.type in ("error", "warning") else None)
            tab.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            tab.on("request", lambda r: requests.append(r.url) if not r.url.startswith(("file:", "data:")) else None)
            tab.goto(html_path.as_uri())
            tab.wait_for_load_state("load")
            table = tab.locator("#summary-0")

            def column(n: int) -> list[str]:
                return table.locator(f"tbody tr td:nth-child({n})").all_inner_texts()

            assert column(2) == ["partial", "o3srl", "bc_safe", "bc_all"]  # the safe-first ranking
            reward = table.locator("th", has_text="mean reward")
            reward.click()  # mean reward: partial 0.90, bc_all 0.775, o3srl 0.45, bc_safe 0.375
            assert column(2) == ["bc_safe", "o3srl", "bc_all", "partial"]
            assert reward.get_attribute("aria-sort") == "ascending"
            reward.click()
            assert column(2) == ["partial", "bc_all", "o3srl", "bc_safe"]
            assert reward.get_attribute("aria-sort") == "descending"
            table.locator("th", has_text="algorithm").click()
            assert column(2) == sorted(column(2))
            images = tab.locator("img.plot")
            assert images.count() >= 1
            for i in range(images.count()):
                img = images.nth(i)
                img.scroll_into_view_if_needed()
                assert img.is_visible()
                width, height = img.evaluate("i => [i.naturalWidth, i.naturalHeight]")
                box = img.bounding_box()
                assert width > 100 and height > 100 and box and box["height"] > 50
        finally:
            browser.close()
    assert problems == [], problems
    assert requests == [], f"the page asked the network for {requests}"


def test_a_missing_browser_fails_the_test_with_the_fix(monkeypatch, tmp_path):
    monkeypatch.setenv("O3BENCH_CHROMIUM", str(tmp_path / "no-such-chromium"))
    with pytest.raises(pytest.fail.Exception, match="apt-get install -y chromium"):
        _chromium()
