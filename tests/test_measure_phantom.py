"""The phantom end to end: the real reconstruction, the phantom's ground-truth masks, 4 keyframes.

Bounds are the issue's targets (see docs/measurements.md for the figures on every preset).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def pis4_result(phantom_pis4):
    from woundview.pipeline.measure import MeasureConfig, run_measure
    from woundview.sources import read_capture
    from woundview.sources.folder import load_masks_dir

    cap = read_capture(phantom_pis4)
    masks = load_masks_dir(phantom_pis4 / "gt" / "masks", cap.frames)
    gt = json.loads((phantom_pis4 / "gt" / "measurements.json").read_text())
    return run_measure(cap, MeasureConfig(), masks=masks), gt


#: the issue's targets: relative for these keys, absolute (mm) for the others
TARGETS_REL = {"area_mm2": 0.02, "perimeter_mm": 0.03, "volume_mm3": 0.05}
TARGETS_MM = {
    "box_length_mm": 1.0,
    "box_width_mm": 1.0,
    "box_depth_mm": 1.0,
    "length_mm": 1.5,
    "width_mm": 1.5,
    "max_depth_mm": 0.5,
}


def test_pis4_against_ground_truth(pis4_result, tmp_path):
    res, gt = pis4_result
    m = res.measurements
    assert m.quality.status in ("ok", "low_confidence"), m.quality.reasons
    v = m.values()
    # every miss at once (the area depends on the reconstructed surface as much as on the labels)
    misses = [
        f"{k} {v[k]:.3f} vs {gt[k]:.3f} ({100 * (v[k] - gt[k]) / gt[k]:+.2f} %, target {100 * t:g} %)"
        for k, t in TARGETS_REL.items()
        if abs(v[k] - gt[k]) > t * abs(gt[k])
    ]
    misses += [
        f"{k} {v[k]:.3f} vs {gt[k]:.3f} ({v[k] - gt[k]:+.3f} mm, target {t:g} mm)"
        for k, t in TARGETS_MM.items()
        if abs(v[k] - gt[k]) > t
    ]
    assert not misses, "; ".join(misses)
    # the head direction: image-up of the reference camera is the phantom's head direction here
    assert np.dot(m.extra["head_direction"]["on_skin_plane_camera"], gt["head_direction"]) > 0.99
    res.write(tmp_path)
    d = json.loads((tmp_path / "measurements.json").read_text())
    assert d["reference_frame"] == gt["reference_frame"]


def test_pis4_head_direction_correction_swaps_length_and_width(pis4_result):
    from woundview.pipeline.measure import remeasure

    res, _ = pis4_result
    other = remeasure(res, head_direction="image-right")
    # length and width swap (to within the skin's curvature)
    assert other.measurements.length_mm == pytest.approx(res.measurements.width_mm, abs=1.5)
    assert other.measurements.area_mm2 == pytest.approx(res.measurements.area_mm2, rel=1e-9)
