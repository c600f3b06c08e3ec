"""The one-page PDF report for the chart (and the HTML report's pictures): rendered with pdfium, one page, the
close-up of the wound (not the whole frame) with its outline, and the numbers of the stored current version."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest

from woundview.export import export_from_store
from woundview.io import write_color, write_mask
from woundview.records import Actor, open_store
from woundview.records.example import write_example_measure_folder
from woundview.records.store import NewVersion

pdfium = pytest.importorskip("pypdfium2", reason="pypdfium2 (the test extra) renders the PDF")
pytest.importorskip("fpdf", reason="fpdf2 writes the PDF")

SKIN, WOUND = (224, 172, 150), (170, 40, 45)
H, W = 480, 640
CENTRE, RADIUS = (430, 300), 22  # a small wound in a whole frame, off centre


def frame_with_small_wound(folder: Path) -> None:
    """The folder's picture as an app capture's frame: the whole view, with a wound of ~1 % of it, and its mask."""
    yy, xx = np.mgrid[0:H, 0:W]
    mask = (xx - CENTRE[0]) ** 2 + (yy - CENTRE[1]) ** 2 < RADIUS**2
    img = np.empty((H, W, 3), np.uint8)
    img[:] = SKIN
    img[mask] = WOUND
    write_color(folder / "image.png", img)
    write_mask(folder / "masks" / "000000.png", mask)


def wound_fraction(rgb: np.ndarray) -> float:
    d = np.abs(rgb[..., :3].astype(int) - np.array(WOUND)).sum(-1)
    return float((d < 40).mean())


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    root = tmp_path_factory.mktemp("pdf")
    a = write_example_measure_folder(root / "a", radius_mm=12, depth_mm=3)
    b = write_example_measure_folder(
        root / "b",
        radius_mm=9,
        depth_mm=3,
        quality="low_confidence",
        reasons=["the segmentation model is unsure of the wound's edge"],
    )
    c = write_example_measure_folder(root / "c", radius_mm=6, depth_mm=2)
    for f in (a, b, c):
        frame_with_small_wound(f)
    store = open_store(root / "data", actor=Actor("tester", "clinician", "pytest"))
    pid = store.create_patient(pseudonym="P-PDF")
    wid = store.add_wound(pid, "not recorded", label="left-heel")  # as the app creates it
    store.save_measurement(wid, a, visited_at="2026-01-05T09:00:00")
    # the second visit: two versions of one sweep, the first (low confidence) shown and saved as current
    saved = store.save_visit(
        wid,
        [NewVersion(b, "automatic"), NewVersion(c, "removed a region on image 1")],
        current=0,
        visited_at="2026-02-02T09:00:00",
    )
    yield {"store": store, "root": root, "wound": wid, "visit": saved[0].visit_id}
    store.close()


def _pdf_text_and_images(path: Path):
    doc = pdfium.PdfDocument(str(path))
    try:
        pages = len(doc)
        page = doc[0]
        text = page.get_textpage().get_text_range()
        images = [
            np.asarray(obj.get_bitmap().to_pil().convert("RGB"))
            for obj in page.get_objects(filter=(pdfium.raw.FPDF_PAGEOBJ_IMAGE,))
        ]
        return pages, text, images
    finally:
        doc.close()


def test_pdf_report_is_one_page_with_the_closeup_and_the_current_versions_numbers(stored, tmp_path):
    from click.testing import CliRunner

    from woundview.cli import main

    out = tmp_path / "visit.pdf"
    r = CliRunner().invoke(
        main,
        [
            "export",
            f"visit:{stored['visit']}",
            "--format",
            "pdf",
            "--out",
            str(out),
            "--data",
            str(stored["root"] / "data"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert out.read_bytes().startswith(b"%PDF-")
    pages, text, images = _pdf_text_and_images(out)
    assert pages == 1
    store = stored["store"]
    cur = store.current_measurement(stored["visit"])
    other = [v for v in store.measurement_versions(stored["visit"]) if v["id"] != cur["id"]][0]
    assert cur["version"] == 1
    u = cur["uncertainty"]
    for key, f, unit in (("area_mm2", 0.01, "cm²"), ("length_mm", 0.1, "cm"), ("width_mm", 0.1, "cm")):
        assert f"{cur[key] * f:.2f} ± {u[key] * f:.2f} {unit}" in text, key
    assert f"{other['area_mm2'] / 100:.2f} ±" not in text  # not the other version's numbers
    assert "Version 1 of 2 (current): automatic" in text
    assert "Low confidence" in text and "LOW CONFIDENCE" in text
    assert "left-heel" in text and "not recorded" not in text
    assert "Intended use" in text and "not a validated medical device" in text.replace("\r\n", " ").replace("\n", " ")
    assert "Healing trend" in text and re.search(r"2026-02-02\s+28\s+", text)
    # the close-up: the wound fills ~10 % of it (0.5 % of the whole frame), with its yellow outline
    assert len(images) >= 2
    best = max(images, key=wound_fraction)
    assert wound_fraction(best) > 0.06 > 10 * np.pi * RADIUS**2 / (H * W)
    yellow = (best[..., 0] > 200) & (best[..., 1] > 190) & (best[..., 2] < 90)
    assert yellow.mean() > 0.005
    assert best.shape[1] / best.shape[0] == pytest.approx(4 / 3, rel=0.05)


def test_html_report_pictures_are_a_closeup_too(stored, tmp_path):
    """The HTML report (a contract: same command, same format) shows the close-up instead of the whole frame."""
    import cv2

    path = export_from_store(stored["store"], f"visit:{stored['visit']}", "report", tmp_path / "r.html")
    html = Path(path).read_text()
    uris = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(uris) >= 2 and "close-up with the measured outline" in html
    first = cv2.cvtColor(
        cv2.imdecode(np.frombuffer(base64.b64decode(uris[0]), np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
    )
    assert wound_fraction(first) > 0.06
    assert "Version 1 of 2 (current): automatic" in html and "not recorded" not in html


def test_pdf_report_deidentified_and_from_a_measure_folder(stored, tmp_path):
    from woundview.export import export_source, write_export

    out = write_export(
        export_source(f"wound:{stored['wound']}", store=stored["store"]), "pdf", tmp_path / "d.pdf", deidentify=True
    )
    pages, text, images = _pdf_text_and_images(out)
    assert pages == 1 and "P-PDF" not in text and "anon-" in text and "2026-02-02" not in text
    assert wound_fraction(max(images, key=wound_fraction)) > 0.06  # the close-up, de-identified too
    folder = write_example_measure_folder(tmp_path / "m", radius_mm=10)
    out = write_export(export_source(folder), "pdf", tmp_path / "m.pdf")
    pages, text, images = _pdf_text_and_images(out)
    doc = json.loads((folder / "measurements.json").read_text())
    assert pages == 1 and f"{doc['area_mm2'] / 100:.2f} ±" in text and images
