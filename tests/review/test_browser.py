"""magvla review in a real browser: Debian's headless Chromium, driven by Playwright, on the page served by the
real server over a copy of a simulated session. Play and seek, reject one episode and trim another from the
keyboard, drag the phase switch, see a CLI decision arrive without a reload; then magvla episodes and
build-dataset see what the page decided.

Chromium comes from Debian's package (``make browser`` installs it; CI runs it): where it is missing this test is
skipped, except in CI (``CI`` set), where that is a failure.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from cli.main import main
from magvla_data.labels import override_path
from magvla_data.review.server import ReviewServer
from magvla_data.review.state import ReviewState

CHROMIUM = Path(os.environ.get("MAGVLA_CHROMIUM", "/usr/bin/chromium"))
# as the machine's notes say Chromium runs here: no sandbox as root, and no background connections (refused)
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM}: no Chromium (make browser installs Debian's package)")
        pytest.skip(f"{CHROMIUM}: no Chromium (make browser installs Debian's package)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        instance = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
        yield instance
        instance.close()


def _rows(raw: Path, capsys: pytest.CaptureFixture) -> dict[int, dict]:
    capsys.readouterr()
    assert main(["episodes", str(raw), "--json"]) == 0
    return {r["index"]: r for r in json.loads(capsys.readouterr().out)["episodes"]}


def test_review_in_the_browser(browser, docs_raw: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    raw = tmp_path / "RAW"
    shutil.copytree(docs_raw, raw)
    with ReviewServer(ReviewState([raw])) as server:
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(server.url)
        page.wait_for_selector("#episodes tbody tr")
        assert page.locator("#episodes tbody tr").count() == 4
        page.wait_for_function("view.data !== null && view.frame === 0")
        first = page.evaluate("list.selected")
        duration = page.evaluate("view.data.duration_s")

        # play, then pause: time moves and the frame on screen follows it
        page.keyboard.press(" ")
        page.wait_for_function("view.t > 0.5 && view.frame > 5")
        page.keyboard.press(" ")
        assert page.evaluate("view.playing") is False

        # seek on the timeline: the slider, the clock and the frame move with it
        box = page.locator("#timeline").bounding_box()
        assert box is not None
        x_mid = page.evaluate(
            f"xOf($('timeline'), {duration / 2}) * $('timeline').getBoundingClientRect().width / $('timeline').width"
        )
        page.mouse.click(box["x"] + x_mid, box["y"] + box["height"] - 30)
        t = page.evaluate("view.t")
        assert abs(t - duration / 2) < 0.05
        assert abs(float(page.locator("#seek").input_value()) - t) <= 1e-3  # the slider steps in ms
        page.wait_for_function("view.frame === frameAt(view.t)")
        assert page.locator("#time").inner_text() == f"{t:.2f} s"

        # reject the episode on screen from the keyboard
        page.keyboard.press("r")
        page.keyboard.type("robot stuck on the wall")
        page.keyboard.press("Enter")
        page.wait_for_function("$('status').textContent.includes('rejected')")
        rejected = first[1]

        # the next episode: trim in at 1 s from the keyboard
        page.keyboard.press("j")
        page.wait_for_function(
            f"list.selected[1] !== {rejected} && view.data && view.data.row.index === list.selected[1]"
        )
        trimmed = page.evaluate("list.selected[1]")
        page.keyboard.press("Shift+ArrowRight")
        page.wait_for_function("Math.abs(view.t - 1) < 1e-6")
        page.keyboard.press("i")
        page.wait_for_function("$('status').textContent.includes('kept')")
        rows = _rows(raw, capsys)
        assert rows[rejected]["status"] == "rejected" and rows[rejected]["reject_reason"] == "robot stuck on the wall"
        assert rows[trimmed]["trim"][0] == 1.0

        # the switch of the trimmed episode (its 3 s end in the approach): put it here from the keyboard, then
        # drag it; each writes the override and labels the episode again
        page.keyboard.press("Shift+ArrowRight")
        page.keyboard.press("s")
        page.wait_for_function("view.data.labels && Math.abs(view.data.labels.switch_time_s - 2) < 0.04")
        box = page.locator("#timeline").bounding_box()  # where it is now (the episode's flags may move it)
        assert box is not None
        scale = page.evaluate("$('timeline').getBoundingClientRect().width / $('timeline').width")
        switch_s = page.evaluate("view.data.labels.switch_time_s")  # 2 s, on the frame the key put it on
        x0, x1 = (page.evaluate(f"xOf($('timeline'), {t})") * scale for t in (switch_s, 1.5))
        y = box["y"] + 27 * scale
        page.mouse.move(box["x"] + x0, y)
        page.mouse.down()
        page.mouse.move(box["x"] + (x0 + x1) / 2, y)
        page.mouse.move(box["x"] + x1, y)
        page.mouse.up()
        page.wait_for_function(  # the override, and the labels made with it
            "Math.abs(view.data.override_switch_s - 1.5) < 0.04"
            " && Math.abs(view.data.labels.switch_time_s - 1.5) < 0.04"
        )
        episode_file = Path(rows[trimmed]["file"])
        assert json.loads(override_path(episode_file).read_text())["ranges"][-1][1:] == [-1, 1]

        # a decision made in the CLI shows on the page without a reload
        capsys.readouterr()
        assert main(["episodes", "accept", str(raw), "--episode", str(rejected)]) == 0
        page.wait_for_function(f"list.rows.find((r) => r.index === {rejected}).status !== 'rejected'", timeout=10_000)
        page.locator(f"#episodes tbody tr[data-index='{rejected}']").click()  # and rejected again, by the button
        page.wait_for_function(f"view.data.row.index === {rejected}")
        page.locator("#reason").fill("robot stuck on the wall")
        page.locator("#reject").click()
        page.wait_for_function("$('status').textContent.includes('rejected')")
        if os.environ.get("MAGVLA_REVIEW_SCREENSHOT"):  # docs/curation.md's picture
            page.locator(f"#episodes tbody tr[data-index='{trimmed}']").click()
            page.wait_for_function(f"view.data.row.index === {trimmed} && view.frame >= 0")
            page.locator("#seek").fill("2")
            page.wait_for_function("view.frame === frameAt(view.t)")
            page.screenshot(path=os.environ["MAGVLA_REVIEW_SCREENSHOT"])
        assert errors == []
        page.close()

    rows = _rows(raw, capsys)
    assert rows[rejected]["status"] == "rejected" and rows[trimmed]["trim"][0] == 1.0
    assert main(["label-phases", str(raw)]) == 0  # the trim made the trimmed episode's labels stale
    capsys.readouterr()
    assert (
        main(
            [
                "build-dataset",
                str(raw),
                "--out",
                str(tmp_path / "DS"),
                "--split",
                "1:1:1",
                "--include-timeout",
                "--json",
            ]
        )
        == 0
    )
    built = json.loads(capsys.readouterr().out)
    assert [d["reason"].split(" (")[0] for d in built["left_out"]] == ["rejected: robot stuck on the wall"]
    assert built["left_out"][0]["episode"].endswith(f"episode_{rejected:06d}")
    assert sum(built["episodes"].values()) == 3
    split = json.loads((tmp_path / "DS" / "split.json").read_text())["episodes"]
    cut = next(e for key, e in split.items() if key.endswith(f"episode_{trimmed:06d}"))
    assert cut["trim"][0] == 1.0 and cut["labels"] == "auto+override" and cut["history_rows"] > 0
