"""``make screenshots``: the console at each stage of a task, as pictures for the README.

    python -m services.orchestrator.console.screenshots [--out docs/console] [--seed 3]

Starts the whole system as ``hitl demo`` does (the simulated world included), the console and
Debian's Chromium, and drives the page as a person would: the live view at view pose 0, an object
selected, its refined grasp awaiting approval, the pick done, a known object located (its model
drawn over the scene), a vetoed grasp in the assisted control, and the high-contrast theme with
switch scanning. The user's clicks land on the largest object the simulator's ground truth shows
(the only use of ground truth, as in the demo). Writes one JPEG per stage into ``--out``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.orchestrator.console.browser import REPO, chromium, console_process
from services.orchestrator.demo import running_system, simulated_click

#: Longest one stage of the page may take to appear (ms): a pick on 2 busy cores.
STAGE_TIMEOUT_MS = 240_000


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.orchestrator.console.screenshots", description=__doc__)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "console")
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    logs = REPO / "run" / "screenshots"
    with running_system(logs) as system, console_process(system.endpoint, logs / "console.log") as url, \
            chromium() as browser:
        from playwright.sync_api import expect

        page = browser.new_page(viewport={"width": 1280, "height": 960})
        page.goto(url)
        page.wait_for_function("window.consoleState.ws && window.consoleState.ws.readyState === 1")

        def shot(name: str) -> None:
            path = args.out / f"{name}.jpg"
            page.evaluate("window.scrollTo(0, 0)")   # the sticky header at the top of the picture
            page.screenshot(path=str(path), type="jpeg", quality=80, full_page=True)
            print(f"-> {path}", flush=True)

        def new_scene(seed: int) -> None:
            page.evaluate(f"window.consoleState.ws.send(JSON.stringify({{type: 'reset', seed: {seed}}}))")
            expect(page.locator("#log")).to_contain_text(f"new scene (seed {seed})", timeout=60_000)
            page.wait_for_function("window.consoleState.liveFrame && window.consoleState.liveFrame.at_view0",
                                   timeout=STAGE_TIMEOUT_MS)

        def select_largest() -> None:
            _, (u, v), (h, w) = simulated_click(system.session, system.robot)
            box = page.locator("#view").bounding_box()
            page.click("#view", position={"x": u * box["width"] / w, "y": v * box["height"] / h})

        new_scene(args.seed)
        shot("1-live-view")
        select_largest()
        shot("2-selected")
        page.click("#pick")
        expect(page.locator("#approve")).to_be_enabled(timeout=STAGE_TIMEOUT_MS)
        shot("3-confirm-grasps")
        page.click("#approve")
        expect(page.locator("#task-caption")).to_contain_text("path", timeout=STAGE_TIMEOUT_MS)
        shot("4-done")
        known = page.locator("#objects button[data-object]")
        if known.count():
            new_scene(args.seed + 1)
            known.first.click()
            expect(page.locator("#approve")).to_be_enabled(timeout=STAGE_TIMEOUT_MS)
            shot("5-known-object")
            page.click("#cancel")
            expect(page.locator("#task-caption")).to_contain_text("path", timeout=60_000)
        new_scene(args.seed + 2)
        select_largest()
        page.click("#pick")
        expect(page.locator("#veto")).to_be_enabled(timeout=STAGE_TIMEOUT_MS)
        page.click("#veto")
        expect(page.locator("#assist-mode")).not_to_have_text("off", timeout=60_000)
        shot("6-assisted-control")
        page.click("#stop")
        page.click("#contrast")
        page.click("#scanning")
        page.select_option("#switches", "2")
        page.keyboard.press("Space")
        shot("7-high-contrast-scanning")
    return 0


if __name__ == "__main__":
    sys.exit(main())
