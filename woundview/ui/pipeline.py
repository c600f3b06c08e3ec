"""The real computation handed to the controller: the same ``run_measure`` as ``woundview measure``.

``default_pipeline()`` builds a :class:`Pipeline` from
``woundview.pipeline.measure`` with the default :class:`MeasureConfig` (the
CLI's defaults, so the app's numbers equal ``woundview measure CAPTURE``),
the shipped segmenter for the live overlay, and :func:`result_view`, which
reads what the UI draws from a ``MeasureResult``.  Nothing here imports viser.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import WoundviewError
from .controller import KeyframeImage, ResultView

log = logging.getLogger(__name__)


@dataclass
class Pipeline:
    """The computation handed to the controller (see :mod:`woundview.ui.controller`); here, where both the
    server that starts the app and :func:`default_pipeline` import it."""

    measure: Callable[..., Any]
    view: Callable[[Any], Any]
    remeasure: Callable[..., Any] | None = None
    load: Callable[[Path], Any] | None = None
    segment: Callable[[Any], Any] | None = None
    about: dict[str, str] = field(default_factory=dict)


class PipelineMissing(WoundviewError):
    """The measurement pipeline this app needs is not installed."""


def _head_angle(spec: str) -> float:
    named = {"image-up": 0.0, "image-right": 90.0, "image-down": 180.0, "image-left": 270.0}
    if spec in named:
        return math.radians(named[spec])
    try:
        x, y, _z = (float(v) for v in spec.split(","))
    except ValueError:
        return 0.0
    return float(np.mod(math.atan2(x, -y), 2 * math.pi))


def head_spec(angle_rad: float) -> str:
    """The head direction ``angle_rad`` clockwise from image-up, as measure's "X,Y,Z" (reference camera frame)."""
    deg = round(math.degrees(angle_rad)) % 360
    named = {0: "image-up", 90: "image-right", 180: "image-down", 270: "image-left"}
    if deg in named:
        return named[deg]
    return f"{math.sin(angle_rad):.6f},{-math.cos(angle_rad):.6f},0"


def _axes(boundary_m: np.ndarray, length_dir: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Length and width segments drawn through the boundary's centre, spanning its extent along each direction."""
    c = boundary_m.mean(axis=0)
    ld = length_dir / np.linalg.norm(length_dir)
    wd = np.cross(normal, ld)
    wd /= np.linalg.norm(wd)
    out = []
    for d in (ld, wd):
        t = (boundary_m - c) @ d
        out.append(np.stack([c + t.min() * d, c + t.max() * d]))
    return out[0], out[1]


class ViewBuilder:
    """``MeasureResult`` → :class:`ResultView`; keeps the captured colour images the result does not hold."""

    def __init__(self) -> None:
        self.colors: dict[int, np.ndarray] = {}

    def remember(self, capture) -> None:
        self.colors = {f.index: f.color for f in capture.frames}

    def __call__(self, result: Any) -> ResultView:
        if isinstance(result, SavedResult):
            return saved_view(result)
        m = result.measurements
        recon = result.reconstruction
        if recon is None:
            raise WoundviewError("; ".join(m.quality.reasons) or "the reconstruction failed")
        mesh = recon.mesh
        outcome = result.outcome
        geo = getattr(outcome, "geometry", None)
        face_labels = loops = None
        length_axis = width_axis = None
        if geo is not None:
            bf = np.asarray(geo.bed.faces)
            if bf.dtype != bool:
                fl = np.zeros(mesh.n_faces, bool)
                fl[bf.astype(np.int64)] = True
                bf = fl
            face_labels = bf
            loops = [np.asarray(geo.boundary.smoothed_m, float)]
            length_axis, width_axis = _axes(
                loops[0], np.asarray(geo.length_axis_m, float), np.asarray(geo.cap.axes[2], float)
            )
        elif outcome is not None:
            face_labels = np.asarray(outcome.face_labels, bool)
        blank = None
        kfs = []
        for v in result.views:
            color = self.colors.get(v.index)
            if color is None:
                blank = blank if blank is not None else np.full(v.depth_m.shape + (3,), 128, np.uint8)
                color = blank
            kfs.append(
                KeyframeImage(
                    v.index,
                    color,
                    v.depth_m,
                    result.masks.get(v.index, v.mask),
                    np.asarray(v.T_reference_keyframe, float),
                )
            )
        extra = m.extra or {}
        other = extra.get("other_beds") or {}
        bed = extra.get("bed") or {}
        head = extra.get("head_direction") or {}
        return ResultView(
            m,
            mesh,
            face_labels,
            loops or [],
            length_axis,
            width_axis,
            kfs,
            result.intrinsics,
            n_beds=1 + int(other.get("count", 0) or 0),
            bed=int(bed.get("rank", 0) or 0),
            head_angle_rad=_head_angle(str(head.get("spec", "image-up"))),
        )


def default_pipeline() -> Pipeline:
    """The app's computation: ``run_measure`` with the default ``MeasureConfig`` — what ``woundview measure`` runs."""
    try:
        from ..pipeline import measure as pm
    except ImportError as exc:
        raise PipelineMissing(f"the measurement pipeline (woundview.pipeline.measure) is not available: {exc}") from exc
    config = pm.MeasureConfig()
    view = ViewBuilder()

    probabilities: dict[int, Any] = {}  # the model's wound probability of a keyframe, computed once

    def probability(index: int):
        if index not in probabilities:
            color = view.colors.get(index)
            p = None
            if color is not None and remeasure.segmenter is not None:
                try:
                    p = remeasure.segmenter.segment(color, crop=config.crop).probability
                except WoundviewError as exc:
                    log.warning("no edge band for the edited keyframe %d: %s", index, exc)
            probabilities[index] = p
        return probabilities[index]

    def measure(capture, *, masks=None, progress=None, partial=None):
        view.remember(capture)
        probabilities.clear()  # frame indices of a new sweep name other images
        cfg = config
        if measure.mesher != config.reconstruct.mesher:  # the app's advanced choice
            from dataclasses import replace

            cfg = replace(config, reconstruct=replace(config.reconstruct, mesher=measure.mesher))
        return pm.run_measure(capture, cfg, masks=masks, progress=progress, partial=partial)

    measure.mesher = config.reconstruct.mesher
    measure.meshers = mesher_choices()

    def remeasure(result, *, masks=None, bed=None, head_angle_rad=None):
        out = pm.remeasure(
            result,
            masks=masks,
            bed_rank=bed,
            head_direction=None if head_angle_rad is None else head_spec(head_angle_rad),
        )
        if masks and result.model_name and out.measurements.quality.status != "rejected":
            # the model's edge band evaluated again on the edited edge (pm.remeasure drops it for edited masks)
            from .edits import rescore_edge_band

            spec = getattr(remeasure.segmenter, "spec", None)
            thr = getattr(spec, "threshold", None) if getattr(spec, "output", None) == "probability" else None
            conf = rescore_edge_band(
                out.measurements.quality,
                out.segmentation,
                out.masks,
                {int(i): probability(int(i)) for i in masks},
                limit=config.edge_band_limit,
                threshold=thr,
            )
            out.segmentation = conf
            out.measurements.extra["segmentation"] = {str(i): c for i, c in sorted(conf.items())} or None
        return out

    remeasure.segmenter = None

    about: dict[str, str] = {}
    segment = None
    try:
        from ..segmentation import Segmenter

        seg = Segmenter()
        remeasure.segmenter = seg
        spec = seg.spec
        about = {
            "model": f"{spec.name} {getattr(spec, 'version', '')}".strip(),
            "licence": spec.licence,
            "training_data": _describe(spec.training_data, _held_out(spec), _tuned_on(spec)),
        }

        def segment(rgb):
            return seg.segment(rgb, crop=None).mask
    except WoundviewError as exc:
        log.warning("no live segmentation overlay: %s", exc)
        about = {"model": "segmentation model not installed", "licence": "—", "training_data": "—"}
    try:
        from .._o3d import open3d

        about["version open3d"] = open3d().__version__
    except Exception:
        pass
    for mod in ("trimesh", "onnxruntime"):
        try:
            about[f"version {mod}"] = __import__(mod).__version__
        except Exception:
            pass
    return Pipeline(measure=measure, view=view, remeasure=remeasure, load=load_saved, segment=segment, about=about)


def _held_out(spec: Any) -> int | None:
    ids = (getattr(spec, "extra", {}) or {}).get("validation", {})
    ids = ids.get("ids") if isinstance(ids, dict) else None
    return len(ids) if isinstance(ids, (list, tuple)) and ids else None


def _tuned_on(spec: Any) -> int | None:
    """Training images kept out of training to tune on (the description's ``training.tune_holdout.ids``)."""
    tr = (getattr(spec, "extra", {}) or {}).get("training", {})
    th = tr.get("tune_holdout") if isinstance(tr, dict) else None
    ids = th.get("ids") if isinstance(th, dict) else None
    return len(ids) if isinstance(ids, (list, tuple)) and ids else None


def mesher_choices() -> dict[str, str]:
    """The app's "advanced" mesher choice: label (with the time it takes) → mesher; DiGS only with its extra."""
    from ..neural_surface import neural_available

    out = {"B-spline (default, seconds)": "bspline"}
    if neural_available():
        out["DiGS neural surface (slow: about 2 min, more on a busy machine)"] = "digs"
    return out


class SavedResult:
    """A version reopened from its folder: what ``measure`` wrote, drawn again (with the keyframe images the
    app stored beside it, if any)."""

    def __init__(self, folder: Path) -> None:
        from ..types import Measurements, Mesh

        self.folder = Path(folder)
        mj = self.folder / "measurements.json"
        self.measurements = Measurements.from_dict(json.loads(mj.read_text()), str(mj))
        self.mesh = Mesh.load_ply(self.folder / "mesh.ply") if (self.folder / "mesh.ply").is_file() else None
        b = self.folder / "boundary.json"
        self.boundary = np.asarray(json.loads(b.read_text()).get("points", []), float) if b.is_file() else None
        self.keyframes = saved_keyframes(self.folder)

    def write(self, out_dir: Path) -> Path:
        import shutil

        shutil.copytree(self.folder, out_dir, dirs_exist_ok=True)
        return Path(out_dir)


def saved_keyframes(folder: Path) -> list[KeyframeImage]:
    """The keyframes a saved version shows: ``keyframes/<frame>.jpg`` (written by the app) with ``masks/`` and
    ``poses.txt``; frames without a stored image are left out (older saves hold none)."""
    from ..errors import CaptureError
    from ..io import read_color, read_mask, read_poses

    folder = Path(folder)
    poses = {}
    if (folder / "poses.txt").is_file():
        try:
            poses = dict(read_poses(folder / "poses.txt"))
        except WoundviewError as exc:
            log.warning("%s: %s", folder / "poses.txt", exc)
    out = []
    for img in sorted((folder / "keyframes").glob("*.jpg")):
        try:
            index = int(img.stem)
        except ValueError:
            continue
        try:
            color = read_color(img)
        except CaptureError as exc:
            log.warning("%s", exc)
            continue
        mask_p = folder / "masks" / f"{img.stem}.png"
        mask = read_mask(mask_p, color.shape[:2]) if mask_p.is_file() else None
        out.append(KeyframeImage(index, color, None, mask, np.asarray(poses.get(index, np.eye(4)), float)))
    return out


def load_saved(folder: Path) -> SavedResult:
    return SavedResult(Path(folder))


def _saved_camera(path: Path):
    """``keyframes/camera.json``: Open3D's intrinsics layout, or the flat ``{width, height, fx, fy, cx, cy}`` of
    older saves (every saved version must reopen)."""
    import json

    from ..sources.folder import read_intrinsics_json
    from ..types import CameraIntrinsics

    try:
        d = json.loads(path.read_text())
    except ValueError as exc:
        raise WoundviewError(f"not valid JSON ({exc})") from exc
    if isinstance(d, dict) and "intrinsic_matrix" not in d and {"width", "fx"} <= d.keys():
        try:
            return CameraIntrinsics(
                int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"])
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise WoundviewError(f"camera description incomplete ({exc})") from exc
    return read_intrinsics_json(path)[0]


def saved_view(result: SavedResult) -> ResultView:
    from ..types import CameraIntrinsics

    if result.mesh is None:
        raise WoundviewError(f"{result.folder}: no mesh.ply to show")
    loops = [result.boundary] if result.boundary is not None and len(result.boundary) >= 3 else []
    intr = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5)
    cj = result.folder / "keyframes" / "camera.json"
    try:  # the capture's own camera (written beside the keyframe images), for the frustums
        if cj.is_file():
            intr = _saved_camera(cj)
    except (OSError, WoundviewError) as exc:
        log.warning("%s: %s", cj, exc)
    length_axis, width_axis = saved_axes(result.measurements.extra or {}, loops)
    return ResultView(
        result.measurements,
        result.mesh,
        bed_faces(result),
        loops,
        length_axis,
        width_axis,
        list(result.keyframes),
        intr,
    )


def saved_axes(extra: dict, loops: list[np.ndarray]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The length and width segments of a reopened version, from what ``measurements.json`` keeps: the head
    direction on the skin plane and the skin cap's normal (issue 14: a reopened result had no lines)."""
    try:
        ld = np.asarray((extra.get("head_direction") or {}).get("on_skin_plane_camera"), float)
        n = np.asarray((extra.get("skin_cap") or {}).get("normal_camera"), float)
    except (TypeError, ValueError):
        return None, None
    if not loops or ld.shape != (3,) or n.shape != (3,) or not np.isfinite(ld).all() or not np.isfinite(n).all():
        return None, None
    if np.linalg.norm(ld) < 1e-9 or np.linalg.norm(np.cross(n, ld)) < 1e-9:
        return None, None
    return _axes(np.asarray(loops[0], float), ld, n)


def bed_faces(result: SavedResult) -> np.ndarray | None:
    """Faces of the saved ``mesh.ply`` that belong to its ``wound_bed.ply``."""
    from ..types import Mesh

    p = result.folder / "wound_bed.ply"
    if result.mesh is None or not p.is_file():
        return None
    try:
        bed = Mesh.load_ply(p)
    except (WoundviewError, OSError, ValueError) as exc:
        log.warning("%s: %s", p, exc)
        return None
    return bed_face_mask(result.mesh, bed)


def bed_face_mask(mesh, bed) -> np.ndarray | None:
    """Faces of ``mesh`` whose three vertices are in ``bed`` (``wound_bed.ply``: a subset of its faces, vertices
    copied exactly)."""
    if bed is None:
        return None

    def rows(a: np.ndarray) -> np.ndarray:
        a = np.ascontiguousarray(a, np.float64)
        return a.view(np.dtype((np.void, a.dtype.itemsize * 3))).ravel()

    mesh_rows, bed_rows = rows(mesh.vertices_m), rows(bed.vertices_m)
    order = np.argsort(mesh_rows)
    pos = np.searchsorted(mesh_rows[order], bed_rows)
    pos = np.clip(pos, 0, len(order) - 1)
    found = mesh_rows[order][pos] == bed_rows
    to_mesh = np.where(found, order[pos], -1)  # bed vertex → mesh vertex
    bf = to_mesh[np.asarray(bed.faces)]
    bf = bf[(bf >= 0).all(axis=1)]

    def keys(f: np.ndarray) -> np.ndarray:
        f = np.sort(np.asarray(f, np.int64), axis=1)
        return (f[:, 0] * (len(mesh_rows) + 1) + f[:, 1]) * (len(mesh_rows) + 1) + f[:, 2]

    return np.isin(keys(mesh.faces), keys(bf))


def _describe(training_data: Any, held_out: int | None = None, tuned_on: int | None = None) -> str:
    """What a model was trained on, in a sentence for the About tab (never a Python list or dict's repr).

    ``held_out``: images of the data set kept out of training (the model description's ``validation.ids``);
    with an ``images`` count the sentence says how many were trained on (issue 14: About said "images: 810",
    the README 710 — both true, of different things).  ``tuned_on``: training images kept out of training to
    tune on (``training.tune_holdout.ids``)."""
    if training_data is None:
        return "not stated"
    if isinstance(training_data, str):
        return training_data
    if isinstance(training_data, (list, tuple)):
        return "; ".join(_describe(t) for t in training_data)
    if not isinstance(training_data, dict):
        return str(training_data)
    d = dict(training_data)
    parts = [str(d.pop("name", "")).strip()]
    n = d.pop("images", None)
    if isinstance(n, int):
        kept_out = ([f"{held_out} held out for testing"] if held_out else []) + (
            [f"{tuned_on} kept out to tune on"] if tuned_on else []
        )
        if kept_out:
            parts.append(
                f"{n - (held_out or 0) - (tuned_on or 0)} images trained on ({n} in the set, {', '.join(kept_out)})"
            )
        else:
            parts.append(f"{n} images")
    d.pop("held_out_validation_ids_file", None)
    lic = d.pop("licence", None)
    if lic:
        parts.append(f"data licence {lic}")
    src = d.pop("source", None)
    if src:
        parts.append(f"from {src}")
    cites = d.pop("citations", None)
    text = ", ".join(p for p in parts if p) + "."
    for k, v in d.items():
        text += f" {str(k).replace('_', ' ').capitalize()}: {_describe(v)}."
    if cites:
        cites = [cites] if isinstance(cites, str) else list(cites)
        text += " Cite: " + "; ".join(str(c) for c in cites) + "."
    return text
