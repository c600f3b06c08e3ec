"""The operator's view on a real viser server, without a browser: what the panel says and what the scene holds
after taps — the "Tap mode" line, and a correction refused because it would remove the whole wound."""

from __future__ import annotations

from contextlib import contextmanager
from html import escape as html_escape
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from _ui_standins import PLANE_Z_M, K, standin_load, standin_measure, standin_remeasure, standin_view, synthetic_frame

from woundview.ui.app import R_WORLD_CAMERA, View
from woundview.ui.controller import AppController, CaptureConfig
from woundview.ui.presentation import tap_mode_text


def stand_in_controller(tmp_path, *, measure=standin_measure, remeasure=standin_remeasure) -> AppController:
    """The app's controller on the stand-in pipeline, replaying 12 synthetic frames, work done inline."""
    return AppController(
        measure=measure,
        view=standin_view,
        remeasure=remeasure,
        load=standin_load,
        data_dir=tmp_path,
        intrinsics=K,
        replay=True,
        capture=CaptureConfig(max_frames=12),
        background=lambda fn: fn(),
    )


def sweep(c: AppController) -> None:
    """A capture of the 12 frames (and the first again, which ends the replay)."""
    assert c.start_capture("tablet").ok
    for i in list(range(12)) + [0]:
        c.on_frame(synthetic_frame(i))


@contextmanager
def operator_view(tmp_path, **pipeline):
    """The operator's view on a real viser server, its capture measured (``pipeline``: measure=, remeasure=)."""
    viser = pytest.importorskip("viser")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        c = stand_in_controller(tmp_path, **pipeline)
        v = View(server, c, operator=True, about_html="")
        sweep(c)
        assert c.stage == "result", c.message
        yield v
    finally:
        server.stop()


@pytest.fixture
def view(tmp_path):
    with operator_view(tmp_path) as v:
        yield v


def event(**kw):
    return SimpleNamespace(client=None, client_id=1, **kw)


def mode(v: View, label: str) -> None:
    v._on_tap_mode(event(target=SimpleNamespace(value=label)))


def tap_keyframe_pixel(v: View, k: int, u: float, w: float, *, apply: bool = True) -> None:
    """A tap on keyframe ``k``'s image as the browser sends it: a ray from the keyframe's camera (world axes)
    through pixel (u, w); it previews the correction, and (``apply``) Apply is pressed — twice where the
    area changes by more than 25 %, the second press confirming."""
    T = np.asarray(v.c.result.view.keyframes[k].T_reference_keyframe, float)
    d_cam = np.array([(u - K.cx) / K.fx, (w - K.cy) / K.fy, 1.0])
    o_ref, d_ref = T[:3, 3], T[:3, :3] @ d_cam
    v._on_image_click(event(ray_origin=tuple(R_WORLD_CAMERA @ o_ref), ray_direction=tuple(R_WORLD_CAMERA @ d_ref)))
    if apply and v.c.pending is not None:
        assert v.btn_apply.visible and v.preview_md.content.startswith("Preview")
        v._on_apply(event())
        if v.c.pending is not None:
            assert v.btn_apply.label.startswith("Confirm") and "25 %" in v.preview_md.content
            v._on_apply(event())
        assert v.c.pending is None and not v.btn_apply.visible


def mesh_node(v: View):
    (m,) = [n for n in v._result_nodes if n.name == "/world/result/mesh"]
    return m


def test_tap_mode_line_follows_the_mode_and_the_tapped_image(view):
    v = view
    assert v.tap_md.content == tap_mode_text("off") and "look" in v.tap_md.content
    mode(v, "Remove region")
    assert v.tap_md.content == tap_mode_text("remove") and "3D surface" in v.tap_md.content
    v.kf_dd.value = v.kf_dd.options[1]
    v._on_keyframe_tap_view(event())
    # the image opens in "look" (a mode chosen for the surface never acts on it unseen), and the line asks
    assert (
        v.tap_mode == "off"
        and v.tap_md.content == tap_mode_text("off", 1)
        and "Choose Add or Remove" in v.tap_md.content
    )
    tap_keyframe_pixel(v, 1, K.cx, K.cy)
    assert v.c.result.number == 1  # a tap in "look" changes nothing
    mode(v, "Remove region")
    assert "tapping keyframe 2's image" in v.tap_md.content and v.btn_kf_back.visible
    # a tap on the wound at the image centre: a new version, back on the surface, and the line says so
    tap_keyframe_pixel(v, 1, K.cx, K.cy)
    assert v.c.result.number == 2 and "image 2" in v.c.result.label
    assert v.tap_md.content == tap_mode_text("remove") and "keyframe" not in v.tap_md.content
    assert not v.btn_kf_back.visible and v._tap_frame is None
    # looking at an image, then back without tapping
    v._on_keyframe_tap_view(event())
    mode(v, "Add region")
    assert v.tap_md.content == tap_mode_text("add", 0)
    v._on_keyframe_back(event())
    assert v.tap_md.content == tap_mode_text("add") and "keyframe" not in v.tap_md.content


def test_a_correction_removing_the_whole_wound_keeps_the_shown_version_and_says_why(view):
    v = view
    mode(v, "Remove region")
    before = mesh_node(v)
    n = len(v.c.result.view.keyframes)
    for k in range(n - 1):  # remove the disk from every keyframe but the last: still a wound
        v.kf_dd.value = v.kf_dd.options[k]
        v._on_keyframe_tap_view(event())
        mode(v, "Remove region")  # the image opens in "look"
        tap_keyframe_pixel(v, k, K.cx, K.cy)
        assert v.c.result.number == k + 2, v.c.correction_note
    shown = v.c.result
    assert shown.view.measurements.area_mm2 > 0
    mesh = mesh_node(v)
    assert mesh is not before and mesh.visible
    # the last keyframe's disk, tapped on the 3D surface at the wound's centre: nothing would be left
    v._on_mesh_click(event(ray_origin=(0.0, 0.0, 0.0), ray_direction=tuple(R_WORLD_CAMERA @ [0, 0, PLANE_Z_M])))
    assert v.c.result is shown and len(v.c.versions) == n  # no rejected version added
    assert mesh_node(v) is mesh and mesh.visible  # the shown version's mesh is still in the scene
    assert "would remove the whole wound" in v.version_md.content
    assert f"Version {shown.number} stays shown" in v.version_md.content
    assert "Rejected" not in v.measure_html.content
    # the note goes when another version is picked
    v.c.select_version(1)
    assert "whole wound" not in v.version_md.content


def test_a_correction_the_pipeline_rejects_is_not_a_version(tmp_path):
    """The same refusal when the masks keep some wound but the pipeline finds nothing to measure."""
    from woundview.types import Measurements, Quality

    def rejecting(result, **changes):
        out = standin_remeasure(result, **changes)
        out.measurements = Measurements(
            quality=Quality("rejected", ["the wound is cut by the image border in every keyframe"])
        )
        return out

    c = stand_in_controller(tmp_path, remeasure=rejecting)
    sweep(c)
    r = c.correct_at_pixel(0, int(K.cx), int(K.cy), "remove")
    assert not r.ok and "cut by the image border" in r.message and "Version 1 stays shown" in r.message
    assert len(c.versions) == 1 and c.stage == "result" and c.correction_note == r.message


# -- zoomed keyframe image ------------------------------------------------------------------------------
def test_wound_crop_box():
    from woundview.ui.edits import wound_crop

    m = np.zeros((480, 640), bool)
    m[200:221, 300:331] = True  # 31 x 21 px
    u0, v0, u1, v1 = wound_crop(m, margin=0.5, min_px=96)
    assert (u1 - u0) * 480 == pytest.approx((v1 - v0) * 640, abs=640)  # the image's aspect ratio
    assert u0 <= 300 and u1 >= 331 and v0 <= 200 and v1 >= 221  # the wound inside
    assert u1 - u0 == 96  # 31·2 = 62 and 21·2·4/3 = 56 px: the minimum width wins
    m[:] = False
    m[470:480, 0:8] = True  # at the corner: the box is shifted into the image, not cut
    u0, v0, u1, v1 = wound_crop(m, min_px=96)
    assert (u0, v1) == (0, 480) and u1 == 96 and v0 == 480 - 72
    assert wound_crop(np.zeros((480, 640), bool)) is None and wound_crop(None) is None
    m[:] = True
    assert wound_crop(m) is None  # the whole image anyway


def test_a_tap_on_the_zoomed_crop_lands_on_the_full_frame_pixel_it_shows():
    """Oracle: a pixel of the displayed crop, taken as a fraction of the crop, is full-frame pixel
    u0 + floor(fraction · (u1 − u0)); a ray through where it is drawn must give exactly that pixel."""
    from woundview.types import CameraIntrinsics
    from woundview.ui.edits import crop_on_plane, pixel_from_ray_on_plane

    K6 = CameraIntrinsics(640, 480, 612.0, 611.0, 321.3, 238.7)
    d = 0.05
    rng = np.random.default_rng(3)
    # the whole image: the same plane the unzoomed view always drew
    c, w, h = crop_on_plane((0, 0, 640, 480), K6, d)
    np.testing.assert_allclose(c, [(319.5 - K6.cx) / K6.fx * d, (239.5 - K6.cy) / K6.fy * d, d])
    assert (w, h) == (640 / K6.fx * d, 480 / K6.fy * d)
    for box in ((300, 200, 396, 272), (0, 408, 96, 480), (544, 0, 640, 72), (0, 0, 640, 480)):
        u0, v0, u1, v1 = box
        c, w, h = crop_on_plane(box, K6, d)
        # every displayed pixel's centre, and random points inside pixels (never on an edge)
        iu, iv = np.meshgrid(np.arange(u1 - u0), np.arange(v1 - v0))
        fu = np.concatenate([(iu.ravel() + 0.5), iu.ravel() + rng.uniform(0.05, 0.95, iu.size)]) / (u1 - u0)
        fv = np.concatenate([(iv.ravel() + 0.5), iv.ravel() + rng.uniform(0.05, 0.95, iv.size)]) / (v1 - v0)
        want_u = u0 + np.floor(fu * (u1 - u0)).astype(int)
        want_v = v0 + np.floor(fv * (v1 - v0)).astype(int)
        for k in rng.choice(len(fu), 400, replace=False):
            p = c + np.array([(fu[k] - 0.5) * w, (fv[k] - 0.5) * h, 0.0])
            origin = rng.normal(0, 1e-3, 3) * [1, 1, 0]  # an eye a little off the camera centre still hits it
            assert pixel_from_ray_on_plane(origin, p - origin, d, K6) == (want_u[k], want_v[k])


def test_zoomed_keyframe_tap_in_the_view(view):
    v = view
    mode(v, "Remove region")
    v.kf_dd.value = v.kf_dd.options[0]
    v._on_keyframe_tap_view(event())
    mode(v, "Remove region")  # the image opens in "look"
    assert v.btn_kf_zoom.visible and v.btn_kf_zoom.label == "Zoom in on the wound"
    v._on_keyframe_zoom(event())
    box = v._tap_box
    assert box is not None and "zoomed in" in v.tap_md.content
    (img,) = v._extra_nodes
    u0, v0, u1, v1 = box
    assert img.render_width == pytest.approx((u1 - u0) / K.fx * v.TAP_PLANE_M)
    assert v.btn_kf_zoom.label == "Show the whole image"
    # a tap through the drawn crop at the wound's centre removes the wound of keyframe 1 only
    tap_keyframe_pixel(v, 0, K.cx, K.cy)
    assert v.c.result.number == 2 and v.c.result.label == "removed a region on image 1"
    assert not v.c.result.view.keyframes[0].mask.any() and v.c.result.view.keyframes[1].mask.any()
    assert not v.btn_kf_zoom.visible and "keyframe" not in v.tap_md.content


# -- each number's own status in the result panel ---------------------------------------------------------
NO_DEPTH = "no measurable depth: the deepest point (0.00 mm) is below the detection limit (1.51 mm)"


def flat_quality():
    """A flat wound's verdict: only the depths, the volume and the box depth low_confidence."""
    from woundview.measure import DEPTH_KEYS
    from woundview.types import Quality

    q = Quality()
    q.downgrade("low_confidence", NO_DEPTH, DEPTH_KEYS)
    return q


def flat_measure(capture, **kw):
    out = standin_measure(capture, **kw)
    out.measurements.box_length_mm, out.measurements.box_width_mm, out.measurements.box_depth_mm = 40.0, 40.0, 0.2
    out.measurements.quality = flat_quality()
    return out


def panel_rows(content: str) -> list[dict]:
    """The measurement table's rows as the browser gets them: {"keys", "status", "th", "cells", "refs", "why"};
    a note row (class "why") is attached to the number row above it."""
    from html.parser import HTMLParser

    rows: list[dict] = []

    class P(HTMLParser):
        cell = None

        def handle_starttag(self, tag, attrs):
            a = dict(attrs)
            if tag == "tr":
                self.cur = {
                    "keys": a.get("data-keys", "").split(),
                    "status": a.get("data-status"),
                    "why_row": "why" in a.get("class", "").split(),
                    "th": "",
                    "cells": [],
                    "refs": [],
                }
                rows.append(self.cur)
            elif tag in ("th", "td"):
                self.cell = tag
                if tag == "th":  # the reasons said once above the table that lowered this row's numbers
                    self.cur["refs"] = [int(x) for x in (a.get("data-refs") or "").split(",") if x]
                if tag == "td":
                    self.cur["cells"].append("")

        def handle_endtag(self, tag):
            if tag in ("th", "td"):
                self.cell = None

        def handle_data(self, data):
            if self.cell == "th":
                self.cur["th"] += data
            elif self.cell == "td":
                self.cur["cells"][-1] += data

    P().feed(content.split("<table", 1)[1])
    out = []
    for r in rows:
        if r["why_row"]:
            assert out and out[-1]["keys"] == r["keys"] and out[-1]["why"] is None, "a note row follows its number"
            out[-1]["why"] = r["cells"][0]
        else:
            out.append({**r, "why": None})
    return out


def test_a_flat_wounds_panel_marks_only_its_depth_numbers_with_the_reason(tmp_path):
    from woundview.measure import DEPTH_KEYS

    with operator_view(tmp_path, measure=flat_measure) as v:
        content = v.measure_html.content
    q = flat_quality()
    rows = panel_rows(content)
    by_keys = {tuple(r["keys"]): r for r in rows}
    # every number has a row, each row's status is its own numbers' worst
    assert {k for r in rows for k in r["keys"]} == set(q.by_measure)
    for r in rows:
        want = "low_confidence" if set(r["keys"]) & set(DEPTH_KEYS) else "ok"
        assert r["status"] == want, r
        assert r["refs"] == [], r  # a reason of a few numbers is noted on their rows, not referred to
        if want == "ok":
            assert r["why"] is None, r  # an ok number carries no mark
        else:
            assert r["why"].startswith("⚠ ") and "Low confidence" in r["why"] and "no measurable depth [1]" in r["why"]
            assert "1.51 mm" not in r["why"]  # the rule is named, the figures stay in the list above
    assert by_keys[("area_mm2",)]["status"] == "ok" and by_keys[("perimeter_mm",)]["status"] == "ok"
    assert by_keys[("max_depth_mm",)]["status"] == "low_confidence"
    # the combined rows name which of their numbers is in doubt: the depth, not the length or width
    for keys in (("length_mm", "width_mm", "max_depth_mm"), ("box_length_mm", "box_width_mm", "box_depth_mm")):
        why = by_keys[keys]["why"]
        assert why == "⚠ D: Low confidence — no measurable depth [1]", why
    # the overall verdict lists the reason in plain words, as reason 1, and in full behind "Details"
    from woundview.ui.words import plain_reason

    head = content.split("<table", 1)[0]
    assert "Quality: Low confidence" in head
    assert (
        f"<ol><li>{html_escape(plain_reason(NO_DEPTH))} <span class='scope'>— max depth, mean depth, volume, "
        f"box D</span></li></ol>"
    ) in head
    assert f"<li>{NO_DEPTH}</li>" in content.split("<summary>Details</summary>", 1)[1]


EDGE = (
    "the segmentation model is unsure of the wound's edge: 16 % of the mask's area has a wound probability "
    "between 0.25 and 0.75 (median keyframe; keyframe 0: 17 %; limit 10 %)"
)
FIT = "surface-fit residual high (0.80 mm)"


def broad_quality():
    """The flat wound's verdict (reason 1, the depths), then the model's unsure edge (reason 2: every number
    but the max depth) and a poor surface fit (reason 3: every number)."""
    from woundview.pipeline.model_masks import EDGE_KEYS

    q = flat_quality()
    q.downgrade("low_confidence", EDGE, EDGE_KEYS)
    q.downgrade("low_confidence", FIT)
    return q


def broad_measure(capture, **kw):
    out = flat_measure(capture, **kw)
    out.measurements.quality = broad_quality()
    return out


def test_reasons_of_most_numbers_are_said_once_and_their_rows_refer_to_them(tmp_path):
    from woundview.types import worse_status

    with operator_view(tmp_path, measure=broad_measure) as v:
        content = v.measure_html.content
    from woundview.ui.words import plain_reason

    q = broad_quality()
    assert q.reasons == [NO_DEPTH, EDGE, FIT] and q.status_of("max_depth_mm") == "low_confidence"
    assert EDGE not in q.reasons_of("max_depth_mm")  # the edge spares the max depth
    head = content.split("<table", 1)[0]
    # each reason once, in the list above the table, with the numbers it lowered
    for reason, scope in (
        (NO_DEPTH, "max depth, mean depth, volume, box D"),
        (EDGE, "every number but max depth"),
        (FIT, "every number"),
    ):
        if reason != NO_DEPTH:  # no row repeats a broad reason's rule (said once, in full, behind "Details")
            assert content.count(html_escape(reason.split(":")[0].split(" (")[0])) == 1, reason
        assert f"<li>{html_escape(plain_reason(reason))} <span class='scope'>— {scope}</span></li>" in head, reason
        assert f"<li>{html_escape(reason)}</li>" in content.split("<summary>Details</summary>", 1)[1], reason
    rows = panel_rows(content)
    assert {k for r in rows for k in r["keys"]} == set(q.by_measure)
    general = {EDGE: 2, FIT: 3}
    for r in rows:
        worst = "ok"
        for k in r["keys"]:
            worst = worse_status(worst, q.status_of(k))
        assert r["status"] == worst == "low_confidence", r  # tinted: no number here is vouched for
        # the row refers to each broad reason that lowered one of its numbers, by its number in the list
        assert r["refs"] == sorted({general[x] for k in r["keys"] for x in q.reasons_of(k) if x in general}), r
        depth = [k for k in r["keys"] if NO_DEPTH in q.reasons_of(k)]
        if not depth:
            assert r["why"] is None, r  # lowered only by reasons said above: no note, the tint and the refs
        elif len(r["keys"]) == 1:
            assert r["why"] == "⚠ Low confidence — no measurable depth [1]", r
        else:
            assert r["why"] == "⚠ D: Low confidence — no measurable depth [1]", r
    by_keys = {tuple(r["keys"]): r for r in rows}
    assert by_keys[("area_mm2",)]["refs"] == [2, 3] and by_keys[("area_mm2",)]["why"] is None
    assert by_keys[("max_depth_mm",)]["refs"] == [3]
    assert by_keys[("perimeter_mm",)]["refs"] == [2, 3]
    # the style sheet draws the tint of a row that is not ok and the references after its label
    css = (Path(__file__).parents[1] / "static" / "style.css").read_text()
    assert "tr.q-low_confidence th" in css and "th[data-refs]::after" in css and "attr(data-refs)" in css


def test_reopened_results_keep_each_numbers_status(tmp_path):
    """measurements.json's quality.by_measure survives reopening (the app's loader and the stand-in's)."""
    import json

    from woundview.types import Measurements, Quality
    from woundview.ui.pipeline import SavedResult

    m = Measurements(
        perimeter_mm=120.0,
        area_mm2=900.0,
        length_mm=40.0,
        width_mm=30.0,
        max_depth_mm=0.3,
        mean_depth_mm=0.1,
        volume_mm3=20.0,
        quality=flat_quality(),
    )
    (tmp_path / "measurements.json").write_text(m.to_json())
    for q in (SavedResult(tmp_path).measurements.quality, standin_load(tmp_path).measurements.quality):
        assert q.status == "low_confidence" and q.reasons == [NO_DEPTH]
        assert q.to_dict() == flat_quality().to_dict()
        assert q.status_of("area_mm2") == "ok" and q.status_of("max_depth_mm") == "low_confidence"
    # an older file without by_measure: every number takes the overall verdict
    old = Quality("low_confidence", ["surface-fit residual high (0.80 mm)"]).to_dict()
    del old["by_measure"]
    (tmp_path / "measurements.json").write_text(json.dumps({**m.to_dict(), "quality": old}))
    q = SavedResult(tmp_path).measurements.quality
    assert {q.status_of(k) for k in q.by_measure} == {"low_confidence"}


def test_the_shown_mesh_stays_until_the_next_one_is_ready(view):
    """Decimating a large mesh for browsers takes seconds: the shown version's mesh must stay in the scene
    meanwhile (removing it first left the 3D view empty, e.g. while a reopened visit was prepared)."""
    v = view
    seen = []
    make = v._browser_mesh

    def watching(cur):
        m = mesh_node(v)  # the mesh shown while the next one is made
        seen.append((m, not m._impl.removed and m.visible))
        return make(cur)

    v._browser_mesh = watching
    first = mesh_node(v)
    v.c.select_version(1)  # the same version drawn again
    assert v.c.correct_at_pixel(0, int(K.cx), int(K.cy), "remove", confirm=True).ok and v.c.result.number == 2
    second = seen[1][0]
    assert [ok for _, ok in seen] == [True, True] and seen[0][0] is first and second is not first
    assert first._impl.removed and second._impl.removed and mesh_node(v).visible  # each replaced once drawn


def test_an_uncertainty_below_the_display_step_is_not_shown_as_zero():
    from woundview.ui.presentation import fmt

    assert fmt(5.6, 0.04, 1.0, 1) == "5.6 ± <0.1"
    assert fmt(5.6, 0.06, 1.0, 1) == "5.6 ± 0.1"
    assert fmt(1676.0, 14.0, 1.0, 0) == "1676 ± 14"
    assert fmt(8360.0, 0.2, 0.001, 2) == "8.36 ± <0.01"
    assert fmt(None, 0.1, 1.0, 1) == "—" and fmt(2.5, None, 1.0, 1) == "2.5"


# -- preliminary numbers (issue 14: outline and area first, the rest as it comes) --------------------------
def _outline_then(measure_after):
    """A pipeline that gives the outline's numbers early (``partial("outline", …)``) and records what the panel
    showed at that moment, then finishes with ``measure_after(result)``."""
    from woundview.types import MEASUREMENT_KEYS

    shown = {}

    def measure(capture, *, masks=None, progress=None, partial=None):
        r = standin_measure(capture, masks=masks, progress=progress)
        m = r.measurements
        loop = np.array([[np.cos(t) * 0.02, np.sin(t) * 0.02, PLANE_Z_M] for t in np.linspace(0, 6.2, 40)])
        partial("outline", {"values": {k: getattr(m, k) for k in MEASUREMENT_KEYS}, "boundary_m": loop})
        shown["panel"] = shown["view"].measure_html.content
        shown["nodes"] = [n.name for n in shown["view"]._result_nodes]
        shown["stage"] = shown["view"].c.stage
        return measure_after(r)

    return measure, shown


def test_preliminary_numbers_show_before_the_result_marked_and_the_result_replaces_them(tmp_path):
    viser = pytest.importorskip("viser")
    measure, shown = _outline_then(lambda r: r)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        c = stand_in_controller(tmp_path, measure=measure)
        shown["view"] = v = View(server, c, operator=True, about_html="")
        sweep(c)
        assert c.stage == "result"
        pre = shown["panel"]
        area = c.result.view.measurements.area_mm2
        assert shown["stage"] == "processing"
        assert "data-testid='measurements-preliminary'" in pre and "data-testid='measurements'>" not in pre
        assert f"{area:.0f}" in pre and f"{area / 100:.2f}" in pre  # the same numbers the result holds
        assert "±" not in pre and "q-ok" not in pre and "do not chart" in pre
        rows = pre.count("<tr ")
        assert rows == pre.count("<tr class='q-preliminary' ") >= 8  # every row marked, none vouched for
        assert shown["nodes"] == ["/world/result/boundary0"]  # the outline drawn in the 3D view at once
        final = v.measure_html.content
        assert "measurements-preliminary" not in final and "data-testid='measurements'" in final
        assert c.preliminary is None and c.sweep_to_preliminary_s <= c.sweep_to_result_s
    finally:
        server.stop()


def test_a_run_that_fails_after_its_preliminary_numbers_leaves_none_shown(tmp_path):
    from woundview.errors import ReconstructionError

    viser = pytest.importorskip("viser")

    def fail(_r):
        raise ReconstructionError("registration lost the wound")

    measure, shown = _outline_then(fail)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        c = stand_in_controller(tmp_path, measure=measure)
        shown["view"] = v = View(server, c, operator=True, about_html="")
        sweep(c)
        assert "measurements-preliminary" in shown["panel"]
        assert c.stage == "failed" and "registration lost the wound" in c.message
        assert "measurements" not in v.measure_html.content and not v._result_nodes
        assert c.preliminary is None and not c.versions
    finally:
        server.stop()


def test_a_pipeline_without_early_results_is_measured_as_before(tmp_path):
    with operator_view(tmp_path) as v:  # standin_measure takes no ``partial``
        assert v.c.sweep_to_preliminary_s is None and v.c.preliminary is None
        assert "data-testid='measurements'" in v.measure_html.content
