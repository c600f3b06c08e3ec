"""What the app says to a nurse (issue 14): plain-language reasons with the engineering detail behind a toggle,
one clinical L × W × D line, the viewer's status line, the About tab, a refused link saying why, and the one
working distance that the live hint, Help, the README and the phantom share."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from woundview.protocol import WORKING_DISTANCE_M, working_distance_text
from woundview.types import Measurements, Quality
from woundview.ui.words import PLAIN_REASONS, plain_reason, viewer_message

ROOT = Path(__file__).resolve().parents[1]
EDGE = (
    "the segmentation model is unsure of the wound's edge: 7 % of the mask's area has a wound probability "
    "between 0.25 and the model's cut (median keyframe; keyframe 26: 7 %; limit 5 %)"
)


def test_every_known_reason_reads_in_plain_words_without_figures():
    assert plain_reason(EDGE) == PLAIN_REASONS[0][1]
    for start, words in PLAIN_REASONS:
        got = plain_reason(start + " (3.2 mm; keyframe 4: 12 %)")
        assert got == words
        assert not re.search(r"\d", got) and "keyframe" not in got and "0.25" not in got, got
    assert plain_reason(
        "area_mm2: the surface model's 2σ (12.00: steep walls rounded, head axis) exceeds the "
        "tolerance it is held to (10.00)"
    ).startswith("The area may be off")
    # the mask edge's share of the judged 2σ (session 10: model masks)
    got = plain_reason(
        "area_mm2: the segmentation mask's edge could move it by more than its tolerance (2σ of the "
        "surface model and the mask's edge 95.10, of which the edge 80.00, against 37.40)"
    )
    assert got.startswith("The area depends on where the wound's edge lies") and not re.search(r"\d", got)
    assert "check the outline" not in got  # a corrected outline keeps the parent's verdict (ui/edits.py)
    # the narrow-bed rule's reason, as woundview/measure/quality.py writes it
    assert plain_reason(
        "the wound bed is only 4.3 mm across, fewer than 8 mm (four of the surface's 2 mm knot "
        "spacings): the smooth surface cannot follow its walls, so its area (the walls' surface), "
        "depths and volume are uncertain"
    ).startswith("The wound is too narrow for its walls")
    # the hidden relief's reason (session 8)
    assert plain_reason(
        "area_mm2: the bed's depth is below the detection limit (1.34 mm), and a bed 10.5 × 3.0 mm "
        "that deep has up to 43 % more surface than a flat one: its area is uncertain (the surface "
        "model's 2σ 11.00, 10.10 of it this, against the tolerance 6.07)"
    ).startswith("The wound is too narrow or shallow")
    assert plain_reason(
        "the skin curves by 109° across the wound's width (more than 90°: a wound wrapped round a "
        "limb): its extent along the skin is uncertain"
    ).startswith("The wound wraps round")
    # an unknown rule is shown by its rule, never hidden
    assert plain_reason("no wound found in any keyframe (0 of 8)") == "No wound found in any keyframe."


def panel(q: Quality, **numbers):
    from woundview.ui.presentation import measurement_html

    m = Measurements(
        **{
            "perimeter_mm": 180.0,
            "area_mm2": 1674.0,
            "length_mm": 55.3,
            "width_mm": 41.2,
            "max_depth_mm": 8.1,
            "mean_depth_mm": 3.0,
            "volume_mm3": 5000.0,
            "box_length_mm": 57.0,
            "box_width_mm": 42.0,
            "box_depth_mm": 9.0,
            **numbers,
        },
        quality=q,
    )

    class RV:
        measurements = m

    return measurement_html(RV(), "1 — automatic", 2.0)


def test_result_panel_plain_reasons_details_toggle_and_one_lwd_line():
    q = Quality()
    q.downgrade("low_confidence", EDGE)
    h = panel(q)
    main, details = h.split("<details", 1)
    verdict = main.split("<table", 1)[0]
    assert "The wound&#x27;s edge is unclear" in verdict and "0.25" not in verdict and "keyframe 26" not in verdict
    # the engineer's words, whole, behind the toggle
    assert "<summary>Details</summary>" in details and "keyframe 26: 7 %; limit 5 %" in details
    # one L × W × D line, the clinical one, in centimetres; the reference box is only in the details
    assert h.count("L × W × D") == 1 and "5.5 × 4.1 × 0.8 cm" in main
    assert "57.0 × 42.0 × 9.0" in details and "57.0 × 42.0" not in main


def test_viewer_status_line_asks_for_nothing_a_viewer_cannot_do():
    ready = "Result ready. Check the outline; tap to correct it if needed."
    assert "tap" not in viewer_message(ready).lower() and viewer_message(ready).startswith("Result ready.")
    assert "press Capture" not in viewer_message("Point the camera at the wound, then press Capture.")
    assert viewer_message("Measuring…") == "Measuring…"
    for msg in (
        "Hold the camera still at the start of the sweep.",
        "Sweep in an arc around the wound, keeping it in view.",
        "The sweep was too short — press Capture and sweep again.",
    ):
        assert viewer_message(msg).startswith("The ") and "press" not in viewer_message(msg), viewer_message(msg)

    from woundview.ui.presentation import status_html

    class C:
        stage, progress, message = "result", ("", 1.0), ready

    assert "tap to correct" in status_html(C(), True) and "tap to correct" not in status_html(C(), False)


def test_about_says_the_training_images_in_words_and_non_commercial_once():
    from woundview.ui.pipeline import _describe
    from woundview.ui.server import about_html

    td = {
        "name": "FUSeg 2021 training split",
        "images": 810,
        "held_out_validation_ids_file": "x.txt",
        "licence": "CC BY-NC",
        "citations": ["A. B., Paper one (2020)", "C. D., Paper two (2024)"],
    }
    text = _describe(td, 100)
    assert "710 images trained on (810 in the set, 100 held out for testing)" in text
    assert "750 images trained on (810 in the set, 60 kept out to tune on)" in _describe(td, None, 60)
    assert "[" not in text and "{" not in text and "Paper one (2020); C. D., Paper two" in text
    about = about_html(
        {"model": "m", "licence": "CC BY-NC 4.0 (non-commercial use only): trained on NC data", "training_data": text},
        "phantom",
    )
    assert about.count("non-commercial use only") == 1 and "[" not in about and ".." not in about
    assert about_html({"licence": "CC BY-NC 4.0"}, "phantom").count("(non-commercial use only)") == 1
    assert ".." not in about_html({"licence": "CC BY-NC 4.0: yours for that."}, "phantom")
    # the README and the shipped model agree: the set's size, the held-out split, the images trained on
    import json

    spec = json.loads((ROOT / "woundview/models/woundview-fuseg-lite0-unet.onnx.json").read_text())
    n, held = spec["training_data"]["images"], len(spec["validation"]["ids"])
    tuned = len(spec["training"]["tune_holdout"]["ids"])
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert f"{n} images" in readme and f"{n - held - tuned} trained on" in readme and f"{held} held out" in readme
    assert f"{tuned} more training images left out of training to tune on" in readme
    text = _describe(spec["training_data"], held, tuned)
    assert (
        f"{n - held - tuned} images trained on ({n} in the set, {held} held out for testing, {tuned} kept out to "
        f"tune on)" in text
    )


def test_a_refused_link_says_whether_it_expired_or_was_used():
    from woundview.ui.access import AccessConfig, AccessGate

    now = [100.0]
    gate = AccessGate("viewer", secure_transport=False, config=AccessConfig(), clock=lambda: now[0])

    def open_link(code: str):
        return gate.decide("GET", f"/?k={code}", {}, "10.0.0.9")

    used = gate.issue_code()
    assert open_link(used).status == 302
    d = open_link(used)
    assert d.status == 401 and b"already used" in d.body and b"expired" not in d.body
    old = gate.issue_code()
    now[0] += 15 * 60 + 1  # a startup link nobody opened for a quarter of an hour
    d = open_link(old)
    assert d.status == 401 and b"has expired" in d.body and b"15 minutes" in d.body and b"already used" not in d.body
    d = open_link("made-up")
    assert d.status == 401 and b"not valid" in d.body


def test_one_working_distance_for_the_hint_help_readme_and_phantom():
    import inspect

    from woundview.phantom.render import hand_held_arc
    from woundview.ui.live import HintLimits

    text = working_distance_text()
    assert text == "40–50 cm" and WORKING_DISTANCE_M == (0.40, 0.50)
    assert (HintLimits().near_m, HintLimits().far_m) == WORKING_DISTANCE_M
    assert inspect.signature(hand_held_arc).parameters["distance_m"].default == WORKING_DISTANCE_M
    help_html = (ROOT / "static" / "help.html").read_text()
    readme = (ROOT / "README.md").read_text()
    for doc in (help_html, readme):
        said = set(re.findall(r"(\d\d)–(\d\d) cm (?:from|away)", doc))
        assert said == {("40", "50")}, said


@pytest.mark.parametrize("dist_m,ok", [(0.30, False), (0.45, True), (0.55, False)])
def test_live_hint_holds_the_protocol_distance(dist_m, ok):
    import numpy as np

    from woundview.ui.live import capture_hints

    depth = np.full((120, 160), dist_m, np.float32)
    rgb = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    h = capture_hints(depth, rgb, None)
    item = h.items[0]
    assert item.ok is ok and (ok or "aim for 40–50 cm" in item.text), item.text


def test_first_pin_is_typed_twice():
    from woundview.ui.session import pin_confirmation_step

    first: list[str] = []
    assert pin_confirmation_step(first, "") == "empty" and first == []
    assert pin_confirmation_step(first, "2468") == "again" and first == ["2468"]
    assert pin_confirmation_step(first, "2469") == "mismatch" and first == []  # start over
    assert pin_confirmation_step(first, "2468") == "again"
    assert pin_confirmation_step(first, "2468") == "confirmed" and first == []


def test_identifier_hint_says_what_is_wrong_as_it_is_typed():
    from woundview.ui.presentation import field_hint, signed_in_label

    assert field_hint("left-heel") == "" and field_hint("P-0042") == ""
    hint = field_hint("left heel")
    assert hint.startswith("⚠ ") and "space" in hint
    assert field_hint("").startswith("⚠ ")
    assert signed_in_label("nurse1", "admin") == "Signed in: nurse1 (admin) — switch user"


def test_length_and_width_labels_sit_at_the_left_and_upper_ends():
    import numpy as np

    from woundview.ui.browser_mesh import label_anchor

    width = np.array([[0.03, 0.0, 0.45], [-0.02, 0.001, 0.45]])
    assert label_anchor(width)[0] == -0.02  # the left end: the text runs rightwards over the wound
    length = np.array([[0.0, 0.02, 0.45], [0.001, -0.025, 0.45]])
    assert label_anchor(length)[1] == -0.025  # the upper end (camera y points down)


def test_a_reopened_version_gets_its_length_and_width_lines_back():
    import numpy as np

    from woundview.ui.pipeline import saved_axes

    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    loop = np.stack([0.03 * np.cos(t), 0.02 * np.sin(t), np.full_like(t, 0.45)], axis=1)  # 60 × 40 mm
    extra = {"head_direction": {"on_skin_plane_camera": [0.0, -1.0, 0.0]}, "skin_cap": {"normal_camera": [0, 0, -1]}}
    la, wa = saved_axes(extra, [loop])
    assert np.linalg.norm(la[1] - la[0]) == pytest.approx(0.04, abs=1e-4)  # along head-to-toe (image up)
    assert np.linalg.norm(wa[1] - wa[0]) == pytest.approx(0.06, abs=1e-4)
    assert saved_axes({}, [loop]) == (None, None)  # an older file without them: no lines, no error


def test_the_first_browser_mesh_is_coarse_and_quick_to_make():
    import numpy as np

    from woundview.types import Mesh
    from woundview.ui.browser_mesh import COARSE_FACES, coarse_browser_mesh

    n = 301  # a 6 × 6 cm sheet, 0.2 mm apart: 180,000 faces
    y, x = np.mgrid[0:n, 0:n] * 0.0002
    verts = np.stack([x.ravel() - 0.03, y.ravel() - 0.03, np.full(n * n, 0.45)], axis=1)
    i = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    faces = np.concatenate([np.stack([i, i + 1, i + n], 1), np.stack([i + 1, i + n + 1, i + n], 1)])
    mesh = Mesh(verts, faces, np.full((n * n, 3), 180, np.uint8), "camera")

    class RV:
        pass

    rv = RV()
    rv.mesh, rv.face_labels = mesh, np.zeros(len(faces), bool)
    v, f, c = coarse_browser_mesh(rv)
    assert 0.5 * COARSE_FACES <= len(f) <= 1.5 * COARSE_FACES, len(f)
    assert v.dtype == np.float32 and c.shape == (len(v), 3) and (c == 180).all()
    assert np.ptp(v[:, 0]) == pytest.approx(0.06, abs=0.003)  # the same extent


def test_a_row_note_never_shows_a_programme_key():
    from woundview.ui.presentation import reason_head

    r = (
        "volume_mm3: the surface model's 2σ (4870.33: steep walls rounded, head axis) exceeds the tolerance it is "
        "held to (376.71)"
    )
    assert reason_head(r) == "may be off by more than its tolerance"
    assert reason_head("no measurable depth: the deepest point (0.4 mm)") == "no measurable depth"


def test_a_number_held_to_its_whole_2sigma_reads_in_words():
    from woundview.ui.words import plain_reason

    text = plain_reason("perimeter_mm: its 2σ (3.17) exceeds the tolerance it is held to (2.86)")
    assert text.startswith("The perimeter may be off by more than its tolerance") and "_mm" not in text
    text = plain_reason(
        "max_depth_mm: its 2σ (0.62) exceeds the tolerance it is held to (0.50) (the skin's level "
        "over the wound or the floor's roughness)"
    )
    assert "maximum depth" in text.lower() and "_mm" not in text and "0.62" not in text
