"""A small synthetic ``woundview measure`` output folder, for tests, benchmarks and trying the store.

The wound is a spherical-cap bowl of rim radius ``a`` and depth ``d`` in a
flat patch of skin 0.3 m in front of the camera (OpenCV axes, metres), so
its numbers are known in closed form: surface area π(a² + d²), perimeter 2πa,
volume πd(3a² + d²)/6, length = width = 2a, maximum depth d.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..io import atomic_write_bytes, write_color, write_mask
from ..types import MEASUREMENT_KEYS, MEASUREMENTS_SCHEMA, Mesh


def bowl_mesh(
    radius_m: float, depth_m: float, *, half_size_m: float = 0.03, n: int = 41, distance_m: float = 0.3
) -> tuple[Mesh, np.ndarray]:
    """A skin patch with a spherical-cap bowl; returns the mesh and the per-face wound label."""
    xs = np.linspace(-half_size_m, half_size_m, n)
    X, Y = np.meshgrid(xs, xs)
    r2 = X**2 + Y**2
    R = (radius_m**2 + depth_m**2) / (2 * depth_m)  # sphere radius of the cap
    inside = r2 < radius_m**2
    Z = np.full_like(X, distance_m)
    # deeper = further from the camera (+Z forward)
    Z[inside] += np.sqrt(np.maximum(R**2 - r2[inside], 0.0)) - (R - depth_m)
    V = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    F = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    colors = np.tile(np.array([[224, 172, 150]], np.uint8), (len(V), 1))
    colors[inside.ravel()] = [170, 40, 45]
    labels = inside.ravel()[F].all(axis=1)
    return Mesh(V, F, colors), labels


def example_measurements(
    radius_mm: float,
    depth_mm: float,
    *,
    quality: str = "ok",
    reasons: list[str] | None = None,
    rel_sigma: float = 0.02,
    by_measure: dict | None = None,
) -> dict:
    """The closed-form numbers of the bowl as a measurements.json document; ``by_measure`` (key →
    ``{"status", "reasons"}``) sets numbers' own statuses, left out: the file has none (as before it existed)."""
    a, d = radius_mm, depth_mm
    values = {
        "perimeter_mm": 2 * math.pi * a,
        "area_mm2": math.pi * (a * a + d * d),
        "box_length_mm": 2 * a,
        "box_width_mm": 2 * a,
        "box_depth_mm": d,
        "length_mm": 2 * a,
        "width_mm": 2 * a,
        "max_depth_mm": d,
        "mean_depth_mm": d / 2,
        "volume_mm3": math.pi * d * (3 * a * a + d * d) / 6,
    }
    doc = {
        "schema": MEASUREMENTS_SCHEMA,
        **values,
        "uncertainty": {k: rel_sigma * v for k, v in values.items()},
        "area_sdc_mm2": 1.96 * math.sqrt(2) * rel_sigma * values["area_mm2"],
        "other_beds": [],
        "head_direction": [0.0, -1.0, 0.0],
        "reference_frame": "reference_camera",
        "keyframes": [0, 10, 20, 30],
        "quality": {"status": quality, "reasons": list(reasons or [])},
        "timings_s": {"total": 1.0},
        "versions": {"woundview": "0.1.0", "segmentation_model": "example-1"},
    }
    if by_measure is not None:
        doc["quality"]["by_measure"] = {
            k: {"status": v["status"], "reasons": list(v.get("reasons", []))} for k, v in by_measure.items()
        }
    if quality == "rejected":
        for k in MEASUREMENT_KEYS:
            doc[k] = None
        doc["uncertainty"] = {k: None for k in MEASUREMENT_KEYS}
        doc["area_sdc_mm2"] = None
    return doc


def write_example_measure_folder(
    out: str | Path,
    *,
    radius_mm: float = 10.0,
    depth_mm: float = 3.0,
    quality: str = "ok",
    reasons: list[str] | None = None,
    by_measure: dict | None = None,
    image: bool = True,
    n: int = 41,
) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    mesh, labels = bowl_mesh(radius_mm / 1000, depth_mm / 1000, n=n)
    mesh.save_ply(out / "mesh.ply")
    used = np.unique(mesh.faces[labels])
    remap = -np.ones(mesh.n_vertices, np.int64)
    remap[used] = np.arange(len(used))
    Mesh(mesh.vertices_m[used], remap[mesh.faces[labels]], mesh.vertex_colors[used]).save_ply(out / "wound_bed.ply")
    doc = example_measurements(radius_mm, depth_mm, quality=quality, reasons=reasons, by_measure=by_measure)
    atomic_write_bytes(out / "measurements.json", (json.dumps(doc, indent=2) + "\n").encode())
    atomic_write_bytes(out / "poses.txt", ("0 " + " ".join(str(v) for v in np.eye(4).ravel()) + "\n").encode())
    atomic_write_bytes(out / "reconstruction.json", json.dumps({"fitness": 0.95, "rmse_m": 0.0004}).encode())
    atomic_write_bytes(out / "boundary.json", json.dumps({"points_m": []}).encode())
    h, w = 120, 160
    yy, xx = np.mgrid[0:h, 0:w]
    mask = (xx - w / 2) ** 2 + (yy - h / 2) ** 2 < (radius_mm * 3) ** 2
    write_mask(out / "masks" / "000000.png", mask)
    if image:
        img = np.empty((h, w, 3), np.uint8)
        img[:] = (224, 172, 150)
        img[mask] = (170, 40, 45)
        write_color(out / "image.png", img)
    return out
