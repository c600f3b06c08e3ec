"""The pictures a report shows: a close-up of the wound with its outline, and the 3D surface around it.

A stored capture's frame shows the whole limb with a small wound in it; the report shows the wound: the photo
is cropped around the outline of the frame's mask (with a margin), the outline drawn on it, and the surface
rendered only around the wound bed.  Shared by the HTML and the PDF report.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..types import Mesh
from .source import ExportRecord

log = logging.getLogger(__name__)

OUTLINE_RGB = (255, 230, 0)  # the app draws the wound's outline in the same yellow on the 3D view's preview
#: the close-up is the outline's box grown by this fraction of its size on each side
MARGIN = 0.6
#: the close-up is enlarged (nearest pixels kept sharp by area interpolation) to at least this width
MIN_WIDTH_PX = 480


def photo_role(rec: ExportRecord) -> str | None:
    """The wound photo: an ``image`` file, else the reference keyframe's image the app stored, else the reference
    frame's colour image of a stored capture."""
    if "image" in rec.files:
        return "image"
    ref = rec.measurements.get("reference_frame")
    if isinstance(ref, int):
        for role in (f"keyframes/{ref:06d}.jpg", f"keyframes/{ref:06d}.png"):
            if role in rec.files:
                return role
    colors = sorted(r for r in rec.files if r.startswith("capture/color/"))
    if colors and isinstance(ref, int) and 0 <= ref < len(colors):
        return colors[ref]
    return None


def mask_role(rec: ExportRecord, photo: str, shape: tuple[int, int]) -> str | None:
    """The mask drawn on ``photo``: the one named like it (a frame's stem), else the reference frame's, else the
    only mask of the photo's size."""
    from ..io import read_mask

    masks = sorted(r for r in rec.files if r.startswith("masks/"))
    stem = Path(photo).stem
    ref = rec.measurements.get("reference_frame")
    for cand in (f"masks/{stem}.png", *([f"masks/{ref:06d}.png"] if isinstance(ref, int) else [])):
        if cand in rec.files:
            return cand
    sized = []
    for r in masks:
        try:
            if read_mask(rec.checked_file(r)).shape == shape:
                sized.append(r)
        except Exception:
            continue
    return sized[0] if len(sized) == 1 else None


def crop_box(
    mask: np.ndarray, aspect: float = 4 / 3, margin: float = MARGIN, min_px: int = 96
) -> tuple[int, int, int, int] | None:
    """(u0, v0, u1, v1), end-exclusive, around the mask's wound: its box grown by ``margin`` on each side, of
    ``aspect`` (width / height), at least ``min_px`` wide, inside the image.  None without a wound."""
    m = np.asarray(mask, bool)
    if not m.any():
        return None
    H, W = m.shape
    vs, us = np.nonzero(m)
    bw, bh = us.max() - us.min() + 1, vs.max() - vs.min() + 1
    cu, cv = (us.min() + us.max() + 1) / 2, (vs.min() + vs.max() + 1) / 2
    w = max(bw * (1 + 2 * margin), bh * (1 + 2 * margin) * aspect, float(min_px))
    h = w / aspect
    if w > W:
        w, h = W, W / aspect
    if h > H:
        h, w = H, H * aspect
    w, h = int(round(min(w, W))), int(round(min(h, H)))
    u0 = int(np.clip(round(cu - w / 2), 0, W - w))
    v0 = int(np.clip(round(cv - h / 2), 0, H - h))
    return u0, v0, u0 + w, v0 + h


def draw_outline(rgb: np.ndarray, mask: np.ndarray, thickness: int = 2) -> np.ndarray:
    import cv2

    out = np.ascontiguousarray(rgb.copy())
    contours, _ = cv2.findContours(np.asarray(mask, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, OUTLINE_RGB, thickness, lineType=cv2.LINE_AA)
    return out


def wound_closeup(rec: ExportRecord) -> tuple[np.ndarray, str] | None:
    """(RGB close-up, caption) of the wound photo with the outline, or None without a photo.  Without a mask of
    the photo's size the whole photo is shown (and the caption says so)."""
    import cv2

    from ..io import read_color, read_mask

    photo = photo_role(rec)
    if photo is None:
        return None
    rgb = read_color(rec.checked_file(photo))
    what = "Wound image" if photo == "image" else "Wound (reference frame of the capture)"
    mrole = mask_role(rec, photo, rgb.shape[:2])
    mask = None
    if mrole is not None:
        try:
            mask = read_mask(rec.checked_file(mrole))
        except Exception as exc:
            log.warning("report: the mask %s is not drawn (%s)", mrole, exc)
    if mask is None or mask.shape != rgb.shape[:2] or not mask.any():
        return rgb, f"{what}; no outline stored for it"
    scale = max(1, int(round(max(rgb.shape[:2]) / 320)))  # the outline as thick on a 1280 px frame as on 320
    u0, v0, u1, v1 = crop_box(mask)
    img = draw_outline(rgb, mask, thickness=max(1, scale))[v0:v1, u0:u1]
    if img.shape[1] < MIN_WIDTH_PX:
        f = MIN_WIDTH_PX / img.shape[1]
        img = cv2.resize(img, (MIN_WIDTH_PX, int(round(img.shape[0] * f))), interpolation=cv2.INTER_CUBIC)
    return img, f"{what}, close-up with the measured outline (yellow)"


def mesh_around_bed(mesh: Mesh, bed: Mesh | None, margin: float = MARGIN) -> Mesh:
    """The faces of ``mesh`` within the wound bed's box grown by ``margin`` of its size (the whole mesh without
    a bed): the 3D view of the wound, not of the limb."""
    if bed is None or bed.n_vertices == 0:
        return mesh
    lo, hi = bed.vertices_m.min(axis=0), bed.vertices_m.max(axis=0)
    pad = (hi - lo).max() * margin
    inside = np.all((mesh.vertices_m >= lo - pad) & (mesh.vertices_m <= hi + pad), axis=1)
    keep = inside[mesh.faces].all(axis=1)
    if keep.sum() < 4:
        return mesh
    f = mesh.faces[keep]
    used, inv = np.unique(f, return_inverse=True)
    colors = None if mesh.vertex_colors is None else mesh.vertex_colors[used]
    return Mesh(mesh.vertices_m[used], inv.reshape(-1, 3), colors, mesh.frame)


def surface_closeup(rec: ExportRecord, *, oblique: bool = True) -> tuple[np.ndarray, str] | None:
    """(RGB picture, caption) of the 3D surface around the wound bed, or None without a mesh."""
    from .render import render_mesh

    role = "mesh" if "mesh" in rec.files else ("wound_bed" if "wound_bed" in rec.files else None)
    if role is None:
        return None
    mesh = Mesh.load_ply(rec.checked_file(role))
    bed = None
    if role == "mesh" and "wound_bed" in rec.files:
        try:
            bed = Mesh.load_ply(rec.checked_file("wound_bed"))
        except Exception as exc:
            log.warning("report: the wound bed is not read (%s)", exc)
    near = mesh_around_bed(mesh, bed)
    tilt = (-35.0, 25.0) if oblique else (0.0, 0.0)
    return render_mesh(near, tilt_deg=tilt), (
        "3D surface around the wound, oblique view" if oblique else "Wound (rendered from the 3D surface)"
    )
