"""The operator console in a real browser (Debian's Chromium, driven by Playwright) against the
whole system: a person picks from the page alone, approves, vetoes, steers, stops; the drawing
is the data the workflow used; axe-core finds nothing; a dead service shows within a second.

The tests run in file order on one page and one system, as one person's session would."""
from __future__ import annotations

import os
import signal

import cv2
import numpy as np
import pytest
from playwright.sync_api import expect

from schemas import keys
from schemas.driver import ArmState
from schemas.orchestrator import WorkflowEvent
from schemas.sim import GroundTruth, GroundTruthRequest
from services.common.client import call
from services.common.topic import TopicLog
from services.core.gripper import BOX_EDGES
from services.orchestrator.demo import simulated_click
from tests.console.conftest import KNOWN_OBJECT, ROBOT

pytestmark = pytest.mark.timeout(600)

#: How long a whole pick may take on 2 busy cores (s).
PICK_TIMEOUT_MS = 240_000


@pytest.fixture(scope="module")
def events(system):
    recorder = TopicLog(system["session"], keys.ORCHESTRATOR_EVENTS, ROBOT)
    yield recorder
    recorder.close()


@pytest.fixture(scope="module")
def arm(system):
    recorder = TopicLog(system["session"], keys.ARM_STATE, ROBOT)
    yield recorder
    recorder.close()


def click_largest_object(page, session) -> tuple[str, int]:
    """Click the centre of the object that view 0 sees largest (ground truth picks the spot, as a
    person's eye would); returns its name and instance id."""
    target, (u, v), (h, w) = simulated_click(session, ROBOT)
    box = page.locator("#view").bounding_box()
    page.click("#view", position={"x": u * box["width"] / w, "y": v * box["height"] / h})
    expect(page.locator("#pick")).to_be_enabled()
    return target.name, target.instance_id


def project(view, points: np.ndarray) -> np.ndarray:
    """The pinhole projection written out here, independently of the console's code."""
    T_cam_base = np.linalg.inv(view.T_base_cam.matrix())
    p = np.asarray(points) @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
    k = view.intrinsics
    return np.column_stack((k.fx_px * p[:, 0] / p[:, 2] + k.cx_px, k.fy_px * p[:, 1] / p[:, 2] + k.cy_px, p[:, 2]))


def new_scene(page, seed: int) -> None:
    page.evaluate(f"window.consoleState.ws.send(JSON.stringify({{type: 'reset', seed: {seed}}}))")
    expect(page.locator("#log")).to_contain_text(f"new scene (seed {seed})", timeout=60_000)
    page.wait_for_function("window.consoleState.liveFrame && window.consoleState.liveFrame.at_view0",
                           timeout=PICK_TIMEOUT_MS)


def test_the_page_passes_axe_in_both_themes(page):
    from axe_playwright_python.sync_playwright import Axe

    expect(page.locator("#services tr[data-service='motion'] td.alive")).to_be_visible(timeout=20_000)
    for theme in ("default", "high contrast"):
        if theme == "high contrast":
            page.click("#contrast")
            expect(page.locator("body")).to_have_class("contrast")
        result = Axe().run(page)
        assert result.violations_count == 0, f"{theme}: {result.generate_report()}"
    page.click("#contrast")


def test_every_control_is_reachable_from_the_keyboard(page):
    page.locator("body").focus()
    reached = set()
    for _ in range(80):
        page.keyboard.press("Tab")
        reached.add(page.evaluate("document.activeElement.id || document.activeElement.dataset.channel + "
                                  "'/' + document.activeElement.dataset.value"))
    wanted = {"stop", "look", "view", "show", "reset", "release", "contrast", "scanning", "switches", "scan-speed",
              "cloud", *(f"{c}/{v}" for c in range(3) for v in (-1, 1))}
    assert wanted <= reached, f"not reachable with Tab: {wanted - reached}"
    expect(page.locator("#objects button[data-object='%s']" % KNOWN_OBJECT)).to_be_visible()


def test_pick_from_the_page_draws_what_the_workflow_used_and_holds(page, system, events, arm):
    session = system["session"]
    new_scene(page, seed=11)
    name, instance = click_largest_object(page, session)
    before = len(events.items)
    page.click("#pick")
    expect(page.locator("#approve")).to_be_enabled(timeout=PICK_TIMEOUT_MS)
    view = events.wait_for(lambda e: e.view is not None, 5, since=before).view
    asked: WorkflowEvent = events.wait_for(lambda e: e.status == "awaiting_confirm", 5, since=before)
    # The task's image, the object (mask or fused cloud) and both grasps are on the page.
    expect(page.locator("#image-caption")).to_contain_text("view pose 0")
    assert page.evaluate("!!(window.consoleState.task.mask || window.consoleState.task.points)"), "no object drawn"
    expect(page.locator("#grasps g[data-which='refined']")).to_have_count(1)
    expect(page.locator("#grasps g[data-which='initial']")).to_have_count(1)

    # Every drawn box edge is the projection of the refined grasp's collision box the workflow sent.
    drawn = page.eval_on_selector_all("#grasps g[data-which='refined'] g[data-box]", """boxes => boxes.map(b =>
        [b.dataset.box, [...b.querySelectorAll('line')].map(l => ['x1','y1','x2','y2'].map(a => +l.getAttribute(a)))])""")
    assert [n for n, _ in drawn] == [b.name for b in asked.boxes_refined]
    for (box_name, lines), box in zip(drawn, asked.boxes_refined):
        uvz = project(view, box.corners_base)
        expected = [[*uvz[a, :2], *uvz[b, :2]] for a, b in BOX_EDGES if uvz[a, 2] > 0 and uvz[b, 2] > 0]
        np.testing.assert_allclose(np.array(lines), np.array(expected), atol=0.02, err_msg=box_name)
    # ... and the fingertip line is where the grasp's fingertips project, in green pixels on screen.
    T = asked.refined.pose.matrix()
    tips = np.array([T[:3, :3] @ [s * asked.refined.width_m / 2, 0, 0] + T[:3, 3] for s in (-1, 1)])
    tips_px = project(view, tips)[:, :2]
    drawn_tips = page.eval_on_selector("#grasps g[data-which='refined'] line.tips",
                                       "l => ['x1','y1','x2','y2'].map(a => +l.getAttribute(a))")
    np.testing.assert_allclose(np.reshape(drawn_tips, (2, 2)), tips_px, atol=0.02)
    png = cv2.imdecode(np.frombuffer(page.locator("#view").screenshot(), np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    scale = png.shape[1] / view.intrinsics.width_px
    green = 0
    samples = [tips_px[0] + f * (tips_px[1] - tips_px[0]) for f in np.linspace(0.1, 0.9, 9)]
    for u, v in samples:
        x, y = int(round(u * scale)), int(round(v * scale))
        patch = png[max(0, y - 2):y + 3, max(0, x - 2):x + 3].reshape(-1, 3).astype(int)
        green += bool((np.abs(patch - [0, 170, 60]).sum(axis=1) < 90).any())
    assert green >= 7, f"the refined fingertip line is green at {green} of 9 points on screen"

    page.click("#approve")
    expect(page.locator("#task-caption")).to_contain_text("success on path", timeout=PICK_TIMEOUT_MS)
    expect(page.locator("#arm")).to_contain_text("holding something", timeout=10_000)
    truth = call(session, keys.SIM_GROUND_TRUTH.key(ROBOT), GroundTruthRequest(), GroundTruth, 30)
    held = next(o for o in truth.objects if o.instance_id == instance)
    assert held.bounds_base[0, 2] > 0.03, f"the {name} is not lifted: its bottom is at {held.bounds_base[0, 2]:.3f} m"
    executed = page.evaluate("window.consoleState.task.done.refined_position_m")
    np.testing.assert_allclose(executed, asked.refined.pose.position_m, atol=1e-4)

    # "Release the object" puts it back down where it was picked and opens the gripper.
    page.click("#release")
    expect(page.locator("#log")).to_contain_text("release:", timeout=PICK_TIMEOUT_MS)
    expect(page.locator("#arm")).not_to_contain_text("holding something", timeout=10_000)
    truth = call(session, keys.SIM_GROUND_TRUTH.key(ROBOT), GroundTruthRequest(), GroundTruth, 30)
    placed = next(o for o in truth.objects if o.instance_id == instance)
    assert placed.bounds_base[0, 2] < 0.02, f"the {name} is not back on the table: {placed.bounds_base[0, 2]:.3f} m"


def test_a_veto_switches_to_assisted_control_and_stop_stops_the_arm(page, system, events, arm):
    session = system["session"]
    new_scene(page, seed=12)
    click_largest_object(page, session)
    page.click("#pick")
    expect(page.locator("#veto")).to_be_enabled(timeout=PICK_TIMEOUT_MS)
    page.click("#veto")
    expect(page.locator("#assist-mode")).to_have_text("pregrasp", timeout=60_000)
    expect(page.locator(".channel button[data-channel='2'][data-value='1']")).to_contain_text("pre-grasp")

    # Holding c3 + (the key E) moves the arm towards the pre-grasp; STOP brakes it at once.
    teleop = TopicLog(session, keys.MOTION_TELEOP, ROBOT)
    try:
        page.locator("body").focus()
        page.keyboard.down("e")
        teleop.wait_for(lambda i: (i.c1, i.c2, i.c3) == (0, 0, 1), 5)
        mark = len(arm.items)
        arm.wait_for(lambda s: s.moving, 20, since=mark)
        page.click("#stop")
        stopped_at = len(arm.items)
        page.keyboard.up("e")
        teleop.wait_for(lambda i: (i.c1, i.c2, i.c3) == (0, 0, 0), 5)
    finally:
        teleop.close()
    still: ArmState = arm.wait_for(lambda s: not s.moving, 5, since=stopped_at)
    first = arm.items.index(still)
    arm.wait_count(first + 50, 5)   # half a second of the 100 Hz stream
    positions = np.array([s.T_base_gripper.position_m for s in arm.items[first:first + 50]])
    assert np.ptp(positions, axis=0).max() < 1e-3, "the arm went on moving after STOP"
    expect(page.locator("#log")).to_contain_text("STOP: the arm is braked")
    expect(page.locator("#assist-mode")).to_have_text("off", timeout=10_000)


def test_switch_scanning_reaches_the_controls_and_points_at_the_image(page):
    page.click("#scanning")
    page.select_option("#switches", "2")   # Space steps, Enter selects: no timing needed
    highlighted = lambda: page.evaluate("document.querySelector('.scan-highlight')?.id")   # noqa: E731
    assert highlighted() == "stop"
    page.keyboard.press("Space")
    assert highlighted() == "camera"
    page.keyboard.press("Enter")             # into the camera group, at its first item: the image
    assert highlighted() == "view"
    page.keyboard.press("Enter")             # the sweeps: a line down (Enter fixes it), then across
    page.keyboard.press("Enter")
    page.keyboard.press("Enter")
    assert page.evaluate("window.consoleState.selected !== null")
    assert highlighted() == "pick"
    page.click("#scanning")
    assert highlighted() is None


def test_a_tablet_selects_by_touch(browser, console):
    tablet = browser.new_context(has_touch=True, is_mobile=True, viewport={"width": 1024, "height": 768})
    try:
        page = tablet.new_page()
        page.goto(console)
        page.wait_for_function("window.consoleState.liveFrame !== null")
        box = page.locator("#view").bounding_box()
        page.tap("#view", position={"x": box["width"] / 2, "y": box["height"] / 3})
        expect(page.locator("#pick")).to_be_enabled()
        selected = page.evaluate("window.consoleState.selected")
        w, h = page.evaluate("[window.consoleState.image.w, window.consoleState.image.h]")
        assert abs(selected["u"] - w / 2) <= 1 and abs(selected["v"] - h / 3) <= 1
        assert page.locator("#stop").bounding_box()["height"] >= 72   # large targets on a small screen too
    finally:
        tablet.close()


def test_a_dead_service_shows_within_a_second(page, system):
    row = page.locator("#services tr[data-service='detect'] td.dead")
    expect(row).to_have_count(0)
    os.kill(system["procs"]["detect"].pid, signal.SIGKILL)
    expect(row).to_contain_text("DEAD", timeout=1000)
    expect(page.locator("#alarm")).to_contain_text("detect")
