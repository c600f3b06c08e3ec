"""The served app in headless Chromium: load, capture, result, correction, the viewer, the cookie.

With the real pipeline installed this runs ``woundview serve`` on the phantom
and checks the numbers on screen equal ``woundview measure`` on the saved
frames; without it, the same browser path runs on the stand-in server.
Screenshots go to ``$WOUNDVIEW_SCREENSHOTS`` (e.g. docs/screenshots) when set.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _browser import dismiss_notifications

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = Path("/usr/bin/chromium")
ROOT = Path(__file__).resolve().parents[1]
PORTRAIT = {"width": 820, "height": 1180}  # a 10" tablet held upright, and on its side
LANDSCAPE = {"width": 1180, "height": 820}


def real_pipeline() -> bool:
    try:
        return (
            importlib.util.find_spec("woundview.pipeline.measure") is not None
            and importlib.util.find_spec("woundview.phantom") is not None
            and hasattr(__import__("woundview.phantom", fromlist=["PhantomSource"]), "PhantomSource")
        )
    except ImportError:
        return False


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    if not CHROMIUM.exists():
        pytest.skip("/usr/bin/chromium is not installed (apt-get install -y chromium)")
    pytest.importorskip("playwright")
    data = tmp_path_factory.mktemp("serve-browser")
    real = real_pipeline() and not os.environ.get("WOUNDVIEW_UI_STANDIN")  # =1: the quick stand-in path
    if real:
        cmd = [
            sys.executable,
            "-m",
            "woundview",
            "serve",
            "--source",
            "phantom:pis4",
            "--port",
            "0",
            "--viewer-port",
            "0",
            "--data",
            str(data),
        ]
    else:
        cmd = [sys.executable, str(ROOT / "tests" / "_ui_standin_server.py"), str(data)]
    log = open(data / "server.log", "w")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, cwd=ROOT)
    try:
        lines = [proc.stdout.readline().strip() for _ in range(2)]
        assert re.fullmatch(r"operator: https?://127\.0\.0\.1:\d+/\?k=[\w-]+", lines[0]), lines
        assert re.fullmatch(r"viewer: https?://127\.0\.0\.1:\d+/\?k=[\w-]+", lines[1]), lines
        yield {
            "operator": lines[0].split(" ", 1)[1],
            "viewer": lines[1].split(" ", 1)[1],
            "data": data,
            "real": real,
            "proc": proc,
            "cmd": cmd,
        }
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        extra = proc.stdout.read() if proc.stdout else ""
        assert extra.strip() == "", f"stdout must hold only the two links, got more: {extra!r}"


_T0 = time.monotonic()


#: counts WebGL context losses on the page (a lost context leaves the 3D view blank until the page reloads)
WATCH_WEBGL = (
    "window.__woundviewGlLost = 0; document.addEventListener('webglcontextlost', "
    "() => { window.__woundviewGlLost += 1; }, true);"
)


def shot(page, name: str) -> None:
    """A screenshot into $WOUNDVIEW_SCREENSHOTS (documentation, not a check: a slow frame never fails the test)."""
    try:
        lost = page.evaluate("window.__woundviewGlLost")
    except Exception:
        lost = "?"
    print(f"{time.monotonic() - _T0:7.1f} s  {name}  (WebGL contexts lost: {lost})")
    folder = os.environ.get("WOUNDVIEW_SCREENSHOTS")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        load, cores = os.getloadavg()[0], os.cpu_count() or 1
        if load > cores:  # the pictures show the app's own times ("processing … s"): say when they are not quiet
            print(f"screenshot {name}: load average {load:.1f} on {cores} cores — its times are a loaded machine's")
        try:
            page.screenshot(path=str(Path(folder) / f"{name}.png"), timeout=60000, animations="disabled")
        except Exception as exc:
            print(f"screenshot {name} skipped: {exc}")


#: a 3D-view pixel counts as drawn when a channel differs from the white background by more than this
DRAWN_LEVEL = 40


def drawn_fraction(page, timeout_ms: float = 60000) -> float:
    """The fraction of the visible 3D view's pixels that are not background: its middle half in height (clear of
    notifications and the title bar), sampled from a screenshot of that region."""
    import cv2
    import numpy as np

    box = page.locator("canvas[data-engine]").first.bounding_box(timeout=180000)
    width = box["width"]  # the panel lies beside or below the 3D view, never over it (check_layout)
    clip = {"x": box["x"], "y": box["y"] + box["height"] * 0.25, "width": width, "height": box["height"] * 0.5}
    png = page.screenshot(clip=clip, timeout=timeout_ms, animations="disabled")
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return float((np.abs(img.astype(np.int16) - 255).max(axis=2) > DRAWN_LEVEL).mean())


def expect_drawn(page, what: str, timeout_s: float = 90.0, shot_timeout_ms: float = 60000) -> float:
    """Wait until the 3D view shows something (at least a quarter of its pixels drawn); fail with ``what`` if it
    stays blank.  A wait, not a timing: software WebGL on a loaded runner may take long over a new mesh."""
    deadline = time.monotonic() + timeout_s
    while True:
        frac = drawn_fraction(page, shot_timeout_ms)
        if frac >= 0.25 or time.monotonic() > deadline:
            break
        time.sleep(2.0)
    print(f"3D view drawn at {what}: {100 * frac:.0f} % of its pixels")
    assert frac >= 0.25, f"the 3D view is blank at {what} ({100 * frac:.1f} % of its pixels drawn)"
    return frac


def field(page, label: str):
    """viser's text input labelled ``label`` (its <label for> names no input id, so get_by_label finds nothing)."""
    return (
        page.locator("label", has_text=label)
        .first.locator("xpath=ancestor::div[contains(@class,'mantine-Flex-root')][1]")
        .locator("input")
    )


def open_tab(page, name: str) -> None:
    tab = page.get_by_role("tab", name=name)
    tab.click(timeout=60000)  # software WebGL on a loaded runner can keep a frame busy for a while
    expect_attr(tab, "aria-selected", "true", 30000)


def expect_attr(locator, name, value, timeout):
    from playwright.sync_api import expect

    expect(locator).to_have_attribute(name, value, timeout=timeout)


def tap_3d_centre(page, offset_px: float = 0.0) -> None:
    """A tap at the centre of the 3D view (where the result view frames the wound), ``offset_px`` right and down."""
    canvas = page.locator("canvas[data-engine]").first
    box = canvas.bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2 + offset_px, box["y"] + box["height"] / 2 + offset_px)


def expect_version(page, pattern, timeout_ms: float) -> None:
    """Wait for the version line; on a refusal, fail at once with the app's words."""
    from playwright.sync_api import expect

    refused = page.locator(".mantine-Notification-root", has_text="Not possible")
    expect(page.get_by_text(pattern).or_(refused).first).to_be_visible(timeout=timeout_ms)
    if not page.get_by_text(pattern).first.is_visible():
        pytest.fail(f"the correction was refused: {refused.first.inner_text()!r}")


def apply_previewed(page, or_refused=None, timeout_ms: float = 120000) -> None:
    """A tap previews its correction: press Apply (and once more where the area changes by more than 25 %, the
    button then asking to confirm). ``or_refused``: a refusal instead of a preview ends the wait."""
    from playwright.sync_api import expect

    apply = page.get_by_role("button", name="Apply correction")
    confirm = page.get_by_role("button", name="Confirm: apply this large change")
    target = apply if or_refused is None else apply.or_(or_refused)
    expect(target.first).to_be_visible(timeout=timeout_ms)
    if not apply.is_visible():
        return
    expect(page.get_by_text("Preview — ").first).to_be_visible(timeout=30000)
    apply.click()
    try:
        expect(confirm).to_be_visible(timeout=3000)
    except AssertionError:
        return
    confirm.click()


def measurements_on(page) -> dict[str, str]:
    table = page.locator("[data-testid=measurements]").first
    rows = {}
    for tr in table.locator("tr:not(.why)").all():  # a number's row; a note row below says why it is not ok
        th, td = tr.locator("th").inner_text(), tr.locator("td.num").inner_text()
        rows[th.strip()] = td.strip()
    return rows


def statuses_on(page) -> dict[str, str]:
    """Each number row's own status as the page shows it (data-status), by the numbers (data-keys) it shows."""
    table = page.locator("[data-testid=measurements]").first
    return {
        tr.get_attribute("data-keys"): tr.get_attribute("data-status") for tr in table.locator("tr:not(.why)").all()
    }


def number(text: str) -> float:
    return float(text.split("±")[0].strip().replace(",", ""))


#: the page's own clock: the Capture press until the status line changes, the sweep's end (the status line says
#: "Measuring") until the outline's preliminary numbers and then the checked numbers' table are on screen —
#: logged, never asserted (a loaded runner is slow)
WATCH_CAPTURE = """() => new Promise((resolve) => {
  const stage = () => { const s = document.querySelector('[data-testid=status]'); return s && s.getAttribute('data-stage'); };
  const btn = [...document.querySelectorAll('button')].find((b) => b.textContent.trim() === 'Capture');
  const t = { press: performance.now() };
  window.__woundviewTimes = t;
  const obs = new MutationObserver(() => {
    const st = stage();
    if (t.feedback === undefined && st !== 'live') { t.feedback = performance.now(); resolve((t.feedback - t.press) / 1000); }
    if (t.processing === undefined && st === 'processing') t.processing = performance.now();
    if (t.preliminary === undefined && document.querySelector('[data-testid=measurements-preliminary]')) t.preliminary = performance.now();
    if (t.numbers === undefined && document.querySelector('[data-testid=measurements]')) t.numbers = performance.now();
    if (t.numbers !== undefined) obs.disconnect();
  });
  obs.observe(document.body, { subtree: true, childList: true, attributes: true, characterData: true });
  btn.click();
})"""


def boxes(page) -> tuple[dict, dict]:
    """(the 3D view's box, the panel's box) as the page lays them out."""
    # long waits: software WebGL on a loaded runner can hold the page's main thread for tens of seconds after a
    # resize (seen: 30 s)
    canvas = page.locator("canvas[data-engine]").first.bounding_box(timeout=180000)
    panel = page.get_by_text(re.compile(r"^woundview — (operator|viewer \(read only\))$")).first
    return canvas, panel.locator("xpath=ancestor::div[contains(@class,'mantine-Paper-root')][1]").bounding_box(
        timeout=180000
    )


#: where an element lies and the box it can be seen in: the viewport narrowed by every scrolling box around it
IN_VIEW = """(el) => { const r = el.getBoundingClientRect();
  let b = {top: 0, bottom: innerHeight, left: 0, right: innerWidth};
  for (let p = el.parentElement; p; p = p.parentElement) {
    const s = getComputedStyle(p);
    if (/(auto|scroll|hidden)/.test(s.overflowY) && p.scrollHeight > p.clientHeight + 1) {
      const q = p.getBoundingClientRect();
      b = {top: Math.max(b.top, q.top), bottom: Math.min(b.bottom, q.bottom),
           left: Math.max(b.left, q.left), right: Math.min(b.right, q.right)};
    }
  }
  return {el: [r.left, r.top, r.right, r.bottom], visible_box: [b.left, b.top, b.right, b.bottom],
          inside: r.height > 0 && r.top >= b.top - 1 && r.bottom <= b.bottom + 1 && r.left >= b.left - 1
                  && r.right <= b.right + 1}; }"""

#: the top of the result: the verdict's line and the one L × W × D line
RESULT_TOP = ("[data-testid=quality] b", "[data-testid=measurements] tr[data-keys='length_mm width_mm max_depth_mm']")


def expect_result_top_in_view(page, what: str, timeout_s: float = 30.0) -> None:
    """The verdict line and the L × W × D line lie inside the viewport and inside the panel's scrolled box, with
    no scrolling by the test (issue 14: in portrait the panel opened scrolled past them). A wait, not a timing:
    the page may still be laying out the panel."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = [page.locator(sel).first.evaluate(IN_VIEW) for sel in RESULT_TOP]
        if all(f["inside"] for f in found) or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert all(f["inside"] for f in found), f"the top of the result is not in view at {what}: {found}"


def scroll_panel_to_top(page) -> None:
    """Scroll every scrolled box around the result back to its top (as the app leaves it at a sweep's end)."""
    page.locator("[data-testid=quality]").first.evaluate(
        "(el) => { for (let p = el.parentElement; p; p = p.parentElement) if (p.scrollTop > 0) p.scrollTop = 0; }"
    )


def check_layout(page, timeout_s: float = 60.0) -> None:
    """Portrait: the 3D view across the whole width, the panel below it; landscape: the panel beside it. Either
    way the 3D view keeps most of the screen's width or height and nothing of it lies under the panel.  A wait,
    not a timing: just after a turn the page may not have laid the canvas out again yet."""
    vp = page.viewport_size
    deadline = time.monotonic() + timeout_s
    while True:
        canvas, panel = boxes(page)
        portrait = vp["height"] > vp["width"]
        laid_out = (
            canvas["width"] >= 0.98 * vp["width"] and canvas["y"] + canvas["height"] <= panel["y"] + 2
            if portrait
            else canvas["x"] + canvas["width"] <= panel["x"] + 2
        )
        if laid_out or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    if vp["height"] > vp["width"]:
        assert canvas["width"] >= 0.98 * vp["width"], (canvas, vp)  # was 55 % beside the panel
        assert canvas["y"] + canvas["height"] <= panel["y"] + 2, (canvas, panel)
        assert canvas["height"] >= 0.4 * vp["height"], canvas
    else:
        assert canvas["x"] + canvas["width"] <= panel["x"] + 2, (canvas, panel)
        assert canvas["width"] >= 0.6 * vp["width"], canvas


def check_panel_words(page) -> None:
    """The result panel a nurse reads: plain reasons (the engineer's behind "Details"), one L × W × D line."""
    quality = page.locator("[data-testid=quality]").first
    words = quality.inner_text()
    assert not re.search(r"0\.25|keyframe \d|limit \d|_mm2|2σ", words), words
    table = page.locator("[data-testid=measurements]").first.inner_text()
    assert table.count("L × W × D") == 1 and "Box" not in table, table
    details = page.locator("[data-testid=details]").first
    if details.count() and "rules behind" in details.inner_html():
        details.locator("summary").click()
        assert re.search(r"keyframe|limit|mm", details.inner_text()), details.inner_text()
        details.locator("summary").click()
    scroll_panel_to_top(page)  # as the Result tab opened, for the screenshots


def test_operator_and_viewer_in_chromium(served):
    from playwright.sync_api import expect, sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM),
            args=["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"],
        )
        cli = None
        try:
            op_ctx = browser.new_context(viewport=PORTRAIT, has_touch=True, accept_downloads=True)
            op_ctx.add_init_script(WATCH_WEBGL)
            op = op_ctx.new_page()
            op.on("console", lambda m: m.type == "error" and print(f"operator page console: {m.text[:300]}"))
            resp = op.goto(served["operator"])
            assert resp is not None and resp.status == 200 and "k=" not in op.url  # redirected to /
            cookies = {c["name"]: c for c in op_ctx.cookies()}
            c = cookies["woundview_operator"]
            assert c["httpOnly"] and c["secure"] and c["sameSite"] == "Strict" and c["domain"] == "127.0.0.1"
            status = op.locator("[data-testid=status]").first
            expect(status).to_have_attribute("data-stage", "live", timeout=60000)
            expect(op.locator("[data-testid=hints]").first).to_be_visible(timeout=30000)
            dismiss_notifications(op)
            if served["real"]:  # the phantom sweeps at the protocol's 40–50 cm, and the hint says so
                expect(op.get_by_text(re.compile(r"^\d\d cm — good distance$"))).to_be_visible(timeout=30000)
            check_layout(op)
            shot(op, "01-live-portrait")
            op.set_viewport_size(LANDSCAPE)
            check_layout(op)
            shot(op, "02-live-landscape")
            op.set_viewport_size(PORTRAIT)
            # the Help page the tablet opens says the protocol's working distance, as the live hint does (issue 14:
            # it accepted 20–50 cm)
            help_page = op_ctx.new_page()
            assert help_page.goto(served["operator"].split("/?", 1)[0] + "/woundview/help.html").status == 200
            said = set(re.findall(r"(\d\d)–(\d\d) cm (?:from|away)", help_page.inner_text("body")))
            assert said == {("40", "50")}, said
            help_page.close()

            # the reused link is refused in another browser, and the page says why
            other = browser.new_context()
            refused = other.new_page()
            assert refused.goto(served["operator"]).status == 401
            expect(refused.get_by_text("already used")).to_be_visible()
            other.close()

            vw_ctx = browser.new_context(viewport=LANDSCAPE, has_touch=True)
            vw = vw_ctx.new_page()
            assert vw.goto(served["viewer"]).status == 200
            vw_status = vw.locator("[data-testid=status]").first
            expect(vw_status).to_be_visible(timeout=60000)
            assert vw.get_by_role("button", name="Capture").count() == 0  # no controls for the viewer
            assert "press Capture" not in vw_status.inner_text()
            dismiss_notifications(vw)

            # Capture: the press shows at once, without a "Done — Capture started." notice
            feedback_s = op.evaluate(WATCH_CAPTURE)
            print(f"Capture press → the status line changed: {feedback_s:.2f} s (target ≤ 0.3 s)")
            expect(status).to_have_attribute(
                "data-stage", re.compile("waiting|capturing|processing|result"), timeout=30000
            )
            assert op.locator(".mantine-Notification-root", has_text="Capture started").count() == 0
            if status.get_attribute("data-stage") in ("waiting", "capturing"):
                shot(op, "03-capturing")
            t_wait = time.monotonic()
            # the phantom renders its first pass slowly, then the pipeline runs (tens of seconds on 2 cores); the
            # outline's numbers come first, marked preliminary (a picture of them when the page still shows them)
            op.wait_for_selector(
                "[data-testid=measurements-preliminary], [data-testid=measurements]", state="attached", timeout=400000
            )
            if op.locator("[data-testid=measurements-preliminary]").count():
                shot(op, "04a-preliminary")
            expect(status).to_have_attribute("data-stage", "result", timeout=400000)
            seen_after_s = time.monotonic() - t_wait
            if served["real"]:  # `woundview measure` on the saved frames runs while the browser goes on
                cli = start_cli_measure(served)
            # the Result tab opened by itself at the sweep's end
            expect(op.get_by_role("tab", name="Result")).to_have_attribute("aria-selected", "true", timeout=30000)
            table = op.locator("[data-testid=measurements]").first
            expect(table).to_be_visible(timeout=30000)
            # ... with its top in view, unscrolled, on the operator's portrait page and the viewer's landscape one
            expect_result_top_in_view(op, "the sweep's end (portrait)")
            expect(vw.get_by_role("tab", name="Result")).to_have_attribute("aria-selected", "true", timeout=30000)
            expect_result_top_in_view(vw, "the sweep's end on the viewer's page (landscape)")
            times = op.evaluate("window.__woundviewTimes")
            # progressive: the outline's numbers were on screen, marked preliminary, before the checked ones
            assert times.get("preliminary") is not None and times["preliminary"] <= times["numbers"], times
            if times.get("processing") is not None and times.get("numbers") is not None:
                print(
                    f"sweep end (status 'Measuring') → the outline's numbers on the operator's screen: "
                    f"{(times['preliminary'] - times['processing']) / 1000:.1f} s (target ≤ 5 s on a quiet "
                    f"machine); → the checked numbers: {(times['numbers'] - times['processing']) / 1000:.1f} s"
                )
            expect(op.get_by_text("Keyframe 1 (frame", exact=False).first).to_be_visible(timeout=30000)
            shown = measurements_on(op)
            shown_status = statuses_on(op)
            area0 = number(shown["Area (mm²)"])
            check_panel_words(op)
            dismiss_notifications(op)
            expect_drawn(op, "the result")
            check_layout(op)
            shot(op, "05-result-portrait")
            op.set_viewport_size(LANDSCAPE)
            check_layout(op)
            expect_result_top_in_view(op, "the result turned to landscape")
            shot(op, "04-result-landscape")
            shot(op, "README")
            op.set_viewport_size(PORTRAIT)

            # the viewer sees the same numbers, and its status line asks for no tap
            open_tab(vw, "Result")
            expect(vw.locator("[data-testid=measurements]").first).to_be_visible(timeout=30000)
            assert measurements_on(vw) == shown
            assert "tap" not in vw_status.inner_text().lower(), vw_status.inner_text()
            shot(vw, "06-viewer-result")

            # corrections are made by a signed-in operator: sign in on the Session tab first (the first account
            # becomes the admin; its PIN is typed twice); the viewer's page still draws too, so the software
            # renderer may keep the operator's frame busy a while
            dismiss_notifications(op)
            open_tab(op, "Session")
            op.get_by_role("button", name="Sign in…").first.click(timeout=90000)
            dialog = op.get_by_role("dialog")
            expect(dialog.get_by_text("first account (admin)")).to_be_visible(timeout=30000)
            dialog.get_by_role("textbox").first.fill("nurse1", timeout=120000)

            def type_pin(pin: str) -> None:
                for k in pin:  # two pages drawing in software on a loaded runner: a click may take a while
                    dialog.get_by_role("button", name=k, exact=True).click(timeout=120000)
                expect(dialog.get_by_text("PIN: " + "•" * len(pin))).to_be_visible(timeout=30000)

            type_pin("2468")
            shot(op, "09-sign-in")
            dialog.get_by_role("button", name="Sign in", exact=True).click(timeout=120000)
            expect(dialog.get_by_text("Type the same PIN again to confirm it.")).to_be_visible(timeout=30000)
            type_pin("2468")
            dialog.get_by_role("button", name="Confirm PIN", exact=True).click(timeout=120000)
            expect(op.get_by_role("button", name="Signed in: nurse1 (admin) — switch user")).to_be_visible(
                timeout=60000
            )
            open_tab(op, "Result")
            # "Add region" tapped on the skin beside the outline adds nothing and says why (issue 14: it added
            # skin, +44 %, and called the result OK): no preview, no new version. The result view frames the
            # wound's largest radius at a quarter of the 3D view's narrower side: 0.36 of it to the right of the
            # centre is skin, clear of the markers above and below the wound
            op.get_by_role("button", name="Add region").click()
            expect(op.get_by_text("Tap mode: add region")).to_be_visible(timeout=30000)
            canvas = op.locator("canvas[data-engine]").first.bounding_box()
            for attempt in range(3):  # a tap dropped by a busy software renderer is tapped again (see above)
                op.mouse.click(
                    canvas["x"] + canvas["width"] / 2 + 0.36 * min(canvas["width"], canvas["height"]),
                    canvas["y"] + canvas["height"] / 2,
                )
                skin_note = op.get_by_text(
                    re.compile(
                        r"Correction not applied: (that looks like the skin|"
                        r"nothing changes there)"
                    )
                )
                try:
                    expect(skin_note.or_(op.get_by_role("button", name="Apply correction")).first).to_be_visible(
                        timeout=40000
                    )
                    break
                except AssertionError:
                    if attempt == 2:
                        raise
            assert (
                op.get_by_role("button", name="Apply correction").count() == 0
                or not op.get_by_role("button", name="Apply correction").is_visible()
            ), "a tap on skin previewed an add"
            expect(skin_note.first).to_be_visible()
            expect(op.get_by_text("Version: 1 — automatic").first).to_be_visible()
            op.get_by_role("button", name="Look").click()
            # a correction on a keyframe image: it opens in "look" (the surface's mode is not carried over
            # silently), then remove the region at its centre
            op.get_by_role("button", name="Remove region").click()
            op.get_by_role("button", name="Tap on this keyframe's image").click()
            expect(op.get_by_role("button", name="Back to the 3D surface")).to_be_visible(timeout=30000)
            expect(op.get_by_text("Choose Add or Remove region first.")).to_be_visible(timeout=30000)
            op.get_by_role("button", name="Remove region").click()
            expect(op.get_by_text("tapping keyframe 1's image")).to_be_visible(timeout=30000)
            shot(op, "07-keyframe-tap")
            # zoomed in on the wound (cropped around it, drawn where its pixels lie): the centre is still the wound
            op.get_by_role("button", name="Zoom in on the wound").click()
            expect(op.get_by_text("zoomed in on the wound")).to_be_visible(timeout=30000)
            shot(op, "07b-keyframe-tap-zoomed")
            tap_3d_centre(op)
            apply_previewed(op)
            expect_version(op, "Version: 2 — removed a region on image 1", 120000)
            # back on the surface, the tap line says so (it said "tapping keyframe 1's image" before)
            expect(
                op.get_by_text("Tap mode: remove region — tap a wrongly included area on the 3D surface")
            ).to_be_visible(timeout=30000)
            # a correction on the surface: remove the wound under the view's centre in every keyframe (a little
            # off the centre, where the length and width axes cross)
            expect(op.get_by_role("button", name="Back to the 3D surface")).to_be_hidden(timeout=30000)
            dismiss_notifications(op)
            # Software WebGL on a loaded 2-core runner sometimes drops a click while it redraws the new
            # version's mesh (seen once in three full runs: no click event reached the server at all);
            # a nurse would tap again, and so does the test — each tap must still produce version 3 or a refusal.
            # The phantom's wound is then gone from every keyframe under that point: a correction that leaves no
            # wound is refused, version 2 (and its mesh) stays shown with the reason beside it.
            v3 = re.compile(r"Version: 3 — removed a region \(\d+ keyframes\)")
            refused_note = op.get_by_text("Correction not applied:")
            for attempt, offset in enumerate((20.0, 28.0, 12.0)):
                tap_3d_centre(op, offset)
                try:
                    apply_previewed(op, or_refused=refused_note)
                    expect(op.get_by_text(v3).or_(refused_note).first).to_be_visible(timeout=40000)
                    break
                except AssertionError:
                    if attempt == 2 or op.locator(".mantine-Notification-root", has_text="Not possible").count():
                        raise
            versions = 3 if op.get_by_text(v3).first.is_visible() else 2
            if versions == 3:
                area1_text = measurements_on(op)["Area (mm²)"]
                assert number(area1_text) < area0  # a rejected version is never added
            else:
                expect(op.get_by_text("Version: 2 — removed a region on image 1")).to_be_visible()
                expect(op.get_by_text("Version 2 stays shown").first).to_be_visible()
                assert "Rejected" not in op.locator("[data-testid=quality]").first.inner_text()
            shot(op, "08-corrected")
            expect(vw.get_by_text(f"Version: {versions}").first).to_be_visible(timeout=30000)
            vw_ctx.close()  # one page less for the software renderer to draw

            # show the automatic version again: it is saved as the visit's current one (the trend uses it)
            op.get_by_role("combobox", name="Version shown").click()
            op.get_by_role("option", name="1 — automatic").click()
            expect(op.get_by_text("Version: 1 — automatic")).to_be_visible(timeout=60000)
            assert measurements_on(op) == shown
            # Save, beside the result (signed in before the corrections: the save dialog comes at once)
            op.get_by_role("button", name="Save result…").first.click()
            # then the save dialog: both identifiers, each checked as it is typed
            save = op.get_by_role("dialog").filter(has_text="Save the result")
            expect(save).to_be_visible(timeout=60000)
            field(save, "Patient identifier").fill("P-0042")
            field(save, "Wound identifier").fill("sacrum 1")
            field(save, "Wound identifier").press("Tab")
            expect(save.get_by_text("no spaces")).to_be_visible(timeout=30000)
            expect(save.get_by_role("button", name="Yes, save")).to_be_disabled(timeout=30000)
            shot(op, "10-confirm-save")
            field(save, "Wound identifier").fill("sacrum-1")
            field(save, "Wound identifier").press("Tab")
            expect(save.get_by_text("no spaces")).to_be_hidden(timeout=30000)
            save.get_by_role("button", name="Yes, save").click()
            expect(op.get_by_text("Saved: visit").first).to_be_attached(timeout=60000)
            check_store(served["data"], versions)
            # the sign-in button says who is signed in; the History tab's hint to sign in is gone for this device
            open_tab(op, "Session")
            expect(op.get_by_role("button", name="Signed in: nurse1 (admin) — switch user")).to_be_visible(
                timeout=30000
            )
            expect(op.get_by_text("Saved: visit").first).to_be_visible(timeout=30000)
            # the Session tab's identifier fields say what is wrong as it is typed
            field(op, "Wound identifier").fill("left heel")
            field(op, "Wound identifier").press("Tab")
            expect(op.get_by_text("Wound: no spaces")).to_be_visible(timeout=30000)
            field(op, "Wound identifier").fill("sacrum-1")
            field(op, "Wound identifier").press("Tab")
            expect(op.get_by_text("Wound: no spaces")).to_be_hidden(timeout=30000)

            # reopen it: the stored visit comes back with its keyframe images and its length and width lines
            open_tab(op, "Capture")
            op.get_by_role("button", name="Back to live view").click()
            expect(status).to_have_attribute("data-stage", "live", timeout=30000)
            open_tab(op, "Session")
            op.get_by_role("button", name="Reopen").click()
            expect(status).to_have_attribute("data-stage", "result", timeout=60000)
            expect(status).to_contain_text("Reopened: a saved visit of", timeout=30000)  # no identifiers for all
            open_tab(op, "Result")
            expect(op.get_by_text("Keyframe 1 (frame", exact=False).first).to_be_visible(timeout=30000)
            # the reopened version's own panel (a reopened version has no processing time), each number's status
            # as when it was measured; every version keeps its number (the automatic one is 1, though it was
            # saved last)
            expect(op.get_by_text(re.compile(r"^Version: 1 — automatic$"))).to_be_visible(timeout=60000)
            assert statuses_on(op) == shown_status and measurements_on(op) == shown
            dismiss_notifications(op)
            expect_drawn(op, "the reopened visit")
            shot(op, "11-reopened")

            # history and an export download
            open_tab(op, "History")
            expect(op.get_by_text("Wound sacrum-1 of patient P-0042")).to_be_visible(timeout=30000)
            expect(op.get_by_text("Area over visits (cm²)")).to_be_visible(timeout=30000)
            assert (
                op.get_by_text("Sign in (Session tab)").count() == 0
                or not op.get_by_text("Sign in (Session tab)").first.is_visible()
            )
            expect_drawn(op, "the History tab")
            shot(op, "12-history-portrait")
            with op.expect_download(timeout=120000) as dl:
                op.get_by_role("button", name="Download export").click()
            report = Path(dl.value.path()).read_text()
            assert dl.value.suggested_filename == "P-0042_sacrum-1_report.html" and "<html" in report.lower()
            # the report is the visit as saved and shown: its current version (the automatic one, 1 of them all),
            # the wound as typed (issue 14: "Measurement 2 version 2" over the automatic numbers, "Wound:
            # left-heel not recorded")
            assert f"Version 1 of {versions} (current): automatic" in report, re.findall(r"Version[^<]{0,60}", report)
            assert "sacrum-1" in report and "not recorded" not in report
            # its picture is the wound's close-up with the outline, not the whole leg (issue 14)
            assert "close-up with the measured outline" in report
            # and the chart's PDF from the same place: one page, the same visit
            op.get_by_role("combobox", name="Export format").click()
            op.get_by_role("option", name="pdf", exact=True).click()
            with op.expect_download(timeout=120000) as dl:
                op.get_by_role("button", name="Download export").click()
            pdf = Path(dl.value.path()).read_bytes()
            assert dl.value.suggested_filename.startswith("P-0042_sacrum-1") and dl.value.suggested_filename.endswith(
                ".pdf"
            ), dl.value.suggested_filename
            assert pdf.startswith(b"%PDF-")
            if importlib.util.find_spec("pypdfium2") is not None:
                import pypdfium2

                assert len(pypdfium2.PdfDocument(pdf)) == 1

            # a new viewer link from the operator's panel, opened by a second viewer: its 3D view draws the
            # reopened wound (logged: how long it stayed blank)
            open_tab(op, "Session")
            op.get_by_role("button", name="New viewer link").click()
            link = op.locator("[data-testid=viewer-link]").first
            expect(link).to_be_visible(timeout=30000)
            expect(op.get_by_text("valid 15 min")).to_be_visible()
            shot(op, "13-viewer-link")
            url = link.inner_text().strip()
            # the link's dialog is closed as a nurse would, before going on (it covers the page)
            op.get_by_role("dialog").filter(has_text="Viewer link").get_by_role("button", name="Close").click()
            expect(op.get_by_role("dialog").filter(has_text="Viewer link")).to_be_hidden(timeout=30000)
            vw2 = browser.new_context(viewport=PORTRAIT).new_page()
            t_open = time.monotonic()
            assert vw2.goto(url).status == 200
            # the app has connected (its status line exists: it sits on the Capture tab, which a page opening on a
            # shown result does not select — on a fast machine the Result tab is chosen before it would show)
            expect(vw2.locator("[data-testid=status]").first).to_be_attached(timeout=60000)
            # a page opened while a result is shown opens on it (it opened on Capture, the result a tap away)
            expect(vw2.get_by_role("tab", name="Result")).to_have_attribute("aria-selected", "true", timeout=60000)
            expect_result_top_in_view(vw2, "a new viewer's page (portrait)")
            dismiss_notifications(vw2)
            # a new page loads the whole scene at once: software WebGL on a loaded runner held it 60 s and more
            expect_drawn(vw2, "a new viewer's 3D view", timeout_s=300.0, shot_timeout_ms=300000)
            print(f"a new viewer's 3D view drawn {time.monotonic() - t_open:.1f} s after opening its link")
            open_tab(vw2, "About")
            about = vw2.locator(".woundview-about").first
            expect(vw2.get_by_text("not a validated medical device")).to_be_visible(timeout=30000)
            expect(vw2.get_by_text("CC BY-NC", exact=False).first).to_be_visible()
            text = about.inner_text()
            # no Python list or dict, the licence's restriction said once (the numbers: test_ui_words)
            assert "[" not in text and "{" not in text and text.count("non-commercial use only") <= 1, text
            dismiss_notifications(vw2)
            shot(vw2, "14-about-portrait")
            again = browser.new_context().new_page()
            assert again.goto(url).status == 401
            expect(again.get_by_text("already used")).to_be_visible()

            # a new capture clears the reopened result from the panel and the 3D view at once
            open_tab(op, "Capture")
            op.get_by_role("button", name="Back to live view").click()
            expect(status).to_have_attribute("data-stage", "live", timeout=30000)
            op.get_by_role("button", name="Capture").click()
            expect(status).to_have_attribute("data-stage", re.compile("waiting|capturing|processing"), timeout=30000)
            open_tab(op, "Result")
            expect(op.locator("[data-testid=no-result]").first).to_be_visible(timeout=30000)
            assert op.locator("[data-testid=measurements]").count() == 0
            print(f"result seen {seen_after_s:.1f} s after Capture was pressed")
            if cli is not None:
                check_equal_to_cli(cli, shown, shown_status)
        finally:
            if cli is not None and cli[0].poll() is None:
                cli[0].kill()
            browser.close()


def check_store(data: Path, versions: int) -> None:
    """The save is one visit with every version (automatic first) and an audit trail saying who, from where."""
    import sqlite3

    db = sqlite3.connect(f"file:{data / 'woundview.sqlite'}?mode=ro", uri=True)
    try:
        rows = db.execute(
            "SELECT m.version, m.reason, m.id, v.current_measurement_id FROM measurements m "
            "JOIN visits v ON v.id = m.visit_id JOIN wounds w ON w.id = v.wound_id "
            "JOIN patients p ON p.id = w.patient_id WHERE p.pseudonym = 'P-0042' AND "
            "w.label = 'sacrum-1' ORDER BY m.version"
        ).fetchall()
        # every version kept, numbered and labelled as the app showed them; the shown one (the automatic, 1)
        # is the visit's current one
        from woundview.records.store import version_label

        assert [r[0] for r in rows] == list(range(1, versions + 1)), rows
        assert version_label(rows[0][1]) == "automatic", rows
        assert all(version_label(r[1]).startswith("removed a region") for r in rows[1:]), rows
        assert {r[3] for r in rows} == {rows[0][2]}, rows
        audit = db.execute("SELECT action, actor, role, origin FROM audit_log ORDER BY id").fetchall()
    finally:
        db.close()
    acts = {(a, who, role) for a, who, role, _ in audit}
    assert ("login", "nurse1", "admin") in acts
    assert any(a == "correct_segmentation" for a, *_ in audit)
    assert any(a == "capture_start" and role == "operator" for a, _, role, _ in audit)
    assert {origin for a, who, _, origin in audit if who == "nurse1"} == {"127.0.0.1"}


def start_cli_measure(served: dict):
    """`woundview measure` on the frames the app wrote, in the background."""
    work = sorted((served["data"] / "work").glob("*/capture"))  # renamed into place once complete
    deadline = time.monotonic() + 240  # written after the result is shown; slow on a loaded runner
    while not work and time.monotonic() < deadline:
        time.sleep(0.5)
        work = sorted((served["data"] / "work").glob("*/capture"))
    assert work, "the app did not save the captured frames"
    out = served["data"] / "cli-measure"
    proc = subprocess.Popen(
        [sys.executable, "-m", "woundview", "measure", str(work[-1]), "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    return proc, out


def check_equal_to_cli(cli, shown: dict[str, str], shown_status: dict[str, str]) -> None:
    """`woundview measure` on the frames the app saved gives the numbers on screen, digit for digit, and each
    row's status on screen is the worst of its numbers' own statuses in measurements.json."""
    proc, out = cli
    _, err = proc.communicate(timeout=300)
    assert proc.returncode in (0, 1), err[-2000:]
    doc = json.loads((out / "measurements.json").read_text())
    from woundview.types import MEASUREMENT_KEYS, Measurements, Quality
    from woundview.ui.presentation import measurement_html

    m = Measurements(
        **{k: doc[k] for k in MEASUREMENT_KEYS},
        uncertainty=doc.get("uncertainty", {}),
        quality=Quality.from_dict(doc["quality"]),
    )

    class _RV:
        measurements = m

    html = measurement_html(_RV(), "x", None)
    for label, value in shown.items():
        assert value in html, f"{label}: app shows {value!r}, woundview measure gives a different number"
    order = ("ok", "low_confidence", "rejected")
    q = m.quality
    assert set(shown_status) and all(shown_status)
    for keys, status in shown_status.items():
        want = max((q.status_of(k) for k in keys.split()), key=order.index) if q.status != "rejected" else "rejected"
        assert status == want, f"row {keys}: app shows {status}, measurements.json says {want}"
