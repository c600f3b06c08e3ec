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

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = Path("/usr/bin/chromium")
ROOT = Path(__file__).resolve().parents[1]
PORTRAIT = {"width": 800, "height": 1280}
LANDSCAPE = {"width": 1280, "height": 800}


def real_pipeline() -> bool:
    try:
        return (importlib.util.find_spec("woundview.pipeline.measure") is not None
                and importlib.util.find_spec("woundview.phantom") is not None
                and hasattr(__import__("woundview.phantom", fromlist=["PhantomSource"]), "PhantomSource"))
    except ImportError:
        return False


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    if not CHROMIUM.exists():
        pytest.skip("/usr/bin/chromium is not installed (apt-get install -y chromium)")
    pytest.importorskip("playwright")
    data = tmp_path_factory.mktemp("serve-browser")
    real = real_pipeline()
    if real:
        cmd = [sys.executable, "-m", "woundview", "serve", "--source", "phantom:pis4", "--port", "0",
               "--viewer-port", "0", "--data", str(data)]
    else:
        cmd = [sys.executable, str(ROOT / "tests" / "_ui_standin_server.py"), str(data)]
    log = open(data / "server.log", "w")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, cwd=ROOT)
    try:
        lines = [proc.stdout.readline().strip() for _ in range(2)]
        assert re.fullmatch(r"operator: https?://127\.0\.0\.1:\d+/\?k=[\w-]+", lines[0]), lines
        assert re.fullmatch(r"viewer: https?://127\.0\.0\.1:\d+/\?k=[\w-]+", lines[1]), lines
        yield {"operator": lines[0].split(" ", 1)[1], "viewer": lines[1].split(" ", 1)[1], "data": data,
               "real": real, "proc": proc, "cmd": cmd}
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        extra = proc.stdout.read() if proc.stdout else ""
        assert extra.strip() == "", f"stdout must hold only the two links, got more: {extra!r}"


def shot(page, name: str) -> None:
    folder = os.environ.get("WOUNDVIEW_SCREENSHOTS")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        time.sleep(0.6)  # let the last frame render
        try:  # software WebGL on a loaded 2-core machine can take long to draw a large mesh
            page.screenshot(path=str(Path(folder) / f"{name}.png"), timeout=120000)
        except Exception as exc:  # noqa: BLE001 — screenshots document, they do not test
            print(f"screenshot {name} skipped: {exc}")


def measurements_on(page) -> dict[str, str]:
    table = page.locator("[data-testid=measurements]").first
    rows = {}
    for tr in table.locator("tr").all():
        th, td = tr.locator("th").inner_text(), tr.locator("td").inner_text()
        rows[th.strip()] = td.strip()
    return rows


def number(text: str) -> float:
    return float(text.split("±")[0].strip().replace(",", ""))


def test_operator_and_viewer_in_chromium(served):
    from playwright.sync_api import expect, sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=[
            "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"])
        try:
            op_ctx = browser.new_context(viewport=PORTRAIT, has_touch=True)
            op = op_ctx.new_page()
            resp = op.goto(served["operator"])
            assert resp is not None and resp.status == 200 and "k=" not in op.url  # redirected to /
            cookies = {c["name"]: c for c in op_ctx.cookies()}
            c = cookies["woundview_operator"]
            assert c["httpOnly"] and c["secure"] and c["sameSite"] == "Strict" and c["domain"] == "127.0.0.1"
            status = op.locator("[data-testid=status]").first
            expect(status).to_have_attribute("data-stage", "live", timeout=30000)
            expect(op.locator("[data-testid=hints]").first).to_be_visible(timeout=15000)
            shot(op, "01-live-portrait")
            op.set_viewport_size(LANDSCAPE)
            shot(op, "02-live-landscape")

            # the reused link is refused in another browser
            other = browser.new_context()
            assert other.new_page().goto(served["operator"]).status == 401
            other.close()

            vw_ctx = browser.new_context(viewport=LANDSCAPE, has_touch=True)
            vw = vw_ctx.new_page()
            assert vw.goto(served["viewer"]).status == 200
            expect(vw.locator("[data-testid=status]").first).to_be_visible(timeout=30000)
            assert vw.get_by_role("button", name="Capture").count() == 0  # no controls for the viewer

            op.get_by_role("button", name="Capture").click()
            expect(status).to_have_attribute("data-stage", re.compile("waiting|capturing|processing|result"),
                                             timeout=10000)
            if status.get_attribute("data-stage") in ("waiting", "capturing"):
                shot(op, "03-capturing")
            t_wait = time.monotonic()
            # the phantom renders its first pass slowly, then the pipeline runs (tens of seconds on 2 cores)
            expect(status).to_have_attribute("data-stage", "result", timeout=400000)
            seen_after_s = time.monotonic() - t_wait
            op.get_by_role("tab", name="Result").click()
            table = op.locator("[data-testid=measurements]").first
            expect(table).to_be_visible(timeout=10000)
            shown = measurements_on(op)
            area0 = number(shown["Area (mm²)"])
            shot(op, "04-result-landscape")
            op.set_viewport_size(PORTRAIT)
            shot(op, "05-result-portrait")
            op.set_viewport_size(LANDSCAPE)

            # the viewer sees the same numbers
            vw.get_by_role("tab", name="Result").click()
            expect(vw.locator("[data-testid=measurements]").first).to_be_visible(timeout=15000)
            assert measurements_on(vw) == shown
            shot(vw, "06-viewer-result")

            if served["real"]:
                check_equal_to_cli(served, shown)

            # a correction by touch: remove (or, if nothing is there to remove, add) the region under the centre
            canvas = op.locator("canvas").first
            box = canvas.bounding_box()
            centre = {"x": box["width"] / 2, "y": box["height"] / 2}
            version_text = op.locator("text=Version: 2").first
            for mode in ("Remove region", "Add region"):
                op.get_by_role("radio", name=mode).or_(op.get_by_role("button", name=mode)).first.click()
                canvas.click(position=centre)
                refused = op.get_by_text(re.compile("Nothing to remove|already wound bed|missed the surface"))
                expect(version_text.or_(refused.first)).to_be_visible(timeout=300000)
                if version_text.is_visible():
                    break
            expect(version_text).to_be_visible(timeout=5000)
            area1_text = measurements_on(op)["Area (mm²)"]
            assert area1_text == "—" or number(area1_text) < area0
            shot(op, "07-corrected")
            expect(vw.locator("text=Version: 2").first).to_be_visible(timeout=15000)

            # sessions: confirm before saving
            op.get_by_role("tab", name="Session").click()
            op.get_by_label("Patient identifier").fill("P-0042")
            op.get_by_label("Wound identifier").fill("sacrum-1")
            op.get_by_label("Wound identifier").press("Tab")
            op.get_by_role("button", name="Save result…").click()
            expect(op.get_by_text("Confirm saving")).to_be_visible(timeout=10000)
            shot(op, "08-confirm-save")
            op.get_by_role("button", name="Yes, save").click()
            expect(op.get_by_text("Saved:")).to_be_visible(timeout=20000)
            sessions = list((served["data"] / "sessions" / "P-0042" / "sacrum-1").glob("*/session.json"))
            assert len(sessions) == 1
            meta = json.loads(sessions[0].read_text())
            assert [v["label"] for v in meta["versions"]][0] == "automatic" and len(meta["versions"]) == 2

            # a new viewer link from the operator's panel, opened by a second viewer
            op.get_by_role("button", name="New viewer link").click()
            link = op.locator("[data-testid=viewer-link]").first
            expect(link).to_be_visible(timeout=10000)
            shot(op, "09-viewer-link")
            vw2 = browser.new_context(viewport=PORTRAIT).new_page()
            assert vw2.goto(link.inner_text().strip()).status == 200
            vw2.get_by_role("tab", name="About").click()
            expect(vw2.get_by_text("not a validated medical device")).to_be_visible(timeout=15000)
            expect(vw2.get_by_text("CC BY-NC", exact=False).first).to_be_visible()
            shot(vw2, "10-about-portrait")
            print(f"result seen {seen_after_s:.1f} s after Capture was pressed")
        finally:
            browser.close()


def check_equal_to_cli(served: dict, shown: dict[str, str]) -> None:
    """`woundview measure` on the frames the app saved gives the numbers on screen."""
    work = sorted((served["data"] / "work").glob("*/capture"))
    deadline = time.monotonic() + 30
    while not work and time.monotonic() < deadline:
        time.sleep(0.5)
        work = sorted((served["data"] / "work").glob("*/capture"))
    assert work, "the app did not save the captured frames"
    out = served["data"] / "cli-measure"
    subprocess.run([sys.executable, "-m", "woundview", "measure", str(work[-1]), "--out", str(out)], check=True,
                   cwd=ROOT, capture_output=True, timeout=240)
    cli = json.loads((out / "measurements.json").read_text())
    from woundview.types import Measurements, Quality
    from woundview.ui.app import measurement_html

    m = Measurements(**{k: cli[k] for k in ("perimeter_mm", "area_mm2", "box_length_mm", "box_width_mm",
                                            "box_depth_mm", "length_mm", "width_mm", "max_depth_mm",
                                            "mean_depth_mm", "volume_mm3")},
                     uncertainty=cli.get("uncertainty", {}), quality=Quality(**cli["quality"]))

    class _RV:
        measurements = m

    html = measurement_html(_RV(), "x", None)
    for label, value in shown.items():
        assert value in html, f"{label}: app shows {value!r}, woundview measure gives a different number"
