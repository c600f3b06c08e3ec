"""Writing a phantom to disk (capture folder or ``.db3``, plus ``gt/``) and reading its ground truth back.

::

    OUT/
      color/ depth/ camera_intrinsic.json device.json   (format="folder"; see woundview.sources.folder)
      capture.db3                                        (format="db3" instead)
      gt/
        masks/<frame name>.png    ground-truth wound masks (any bed), one per frame
        poses.txt                 one line per frame: the 16 numbers of T_world_camera, row by row (metres)
        surface.ply               the rendered skin and beds with their sub-mm relief (world frame, metres)
        wound_bed.ply             the main bed's fine mesh without the relief (world frame, metres)
        measurements.json         the measure command's keys, computed on the analytic bed

The ground-truth masks are never written to ``OUT/masks/``: measuring a
phantom exercises the segmenter unless ``--masks OUT/gt/masks`` is asked for.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np

from ..errors import CaptureError, InputError
from ..io import atomic_write_bytes, read_mask, write_json, write_mask
from ..types import Mesh
from .family import draw_member, params_json, spec_of
from .groundtruth import PhantomGroundTruth
from .shapes import PhantomSpec, get_preset

log = logging.getLogger(__name__)

__all__ = ["write_phantom", "write_member", "write_ground_truth", "read_ground_truth", "read_gt_poses"]

#: what a phantom output holds; an existing OUT with only these is a previous phantom output and is replaced
_OWN_ENTRIES = {"color", "depth", "gt", "camera_intrinsic.json", "device.json", "capture.db3"}
FORMATS = ("folder", "db3")


def _is_phantom_output(out: Path) -> bool:
    m = out / "gt" / "measurements.json"
    try:
        return "phantom" in json.loads(m.read_text())
    except (OSError, ValueError, TypeError):
        return False


def prepare_output(out: Path) -> None:
    """Make ``out`` ready: create it, or clear a previous phantom output; refuse anything else that is not empty."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CaptureError(f"{out}: exists and is not a folder")
    if not out.exists():
        out.mkdir(parents=True)
        return
    entries = {p.name for p in out.iterdir()}
    if not entries:
        return
    if not _is_phantom_output(out):
        raise CaptureError(
            f"{out}: the folder is not empty and is not a previous phantom output; choose a new or empty folder"
        )
    foreign = sorted(entries - _OWN_ENTRIES)
    if foreign:
        raise CaptureError(
            f"{out}: a previous phantom output, but it also holds {', '.join(foreign[:3])}; refusing to replace it"
        )
    for name in entries:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()
    log.info("%s: replaced a previous phantom output", out)


def write_poses_16(path: Path, poses: list[np.ndarray]) -> None:
    lines = [" ".join(f"{x:.12g}" for x in np.asarray(T, float).reshape(-1)) for T in poses]
    atomic_write_bytes(Path(path), ("\n".join(lines) + "\n").encode())


def read_gt_poses(path: str | Path) -> list[np.ndarray]:
    """``gt/poses.txt`` → the list of ``T_world_camera`` (one per frame)."""
    path = Path(path)
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            vals = [float(x) for x in line.split()]
        except ValueError as exc:
            raise CaptureError(f"{path}:{n}: {exc}") from exc
        if len(vals) != 16:
            raise CaptureError(f"{path}:{n}: expected the 16 numbers of a 4x4 pose, got {len(vals)}")
        out.append(np.array(vals).reshape(4, 4))
    return out


def write_ground_truth(gt_dir: Path, gt: PhantomGroundTruth, frame_names: list[str]) -> None:
    gt_dir = Path(gt_dir)
    (gt_dir / "masks").mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(frame_names):
        write_mask(gt_dir / "masks" / f"{name}.png", gt.masks[i])
    write_poses_16(gt_dir / "poses.txt", gt.T_world_camera)
    gt.surface.save_ply(gt_dir / "surface.ply")
    gt.wound_bed.save_ply(gt_dir / "wound_bed.ply")
    write_json(gt_dir / "measurements.json", gt.measurements)


def write_phantom(
    out: str | Path,
    *,
    preset: str | PhantomSpec = "pis4",
    frames: int = 40,
    seed: int = 0,
    skin: str = "medium",
    markers: bool = True,
    format: str = "folder",
    progress=None,
    poses: list[np.ndarray] | None = None,
    phantom_extra: dict | None = None,
) -> Path:
    """Render a phantom and write it with its ground truth; returns the capture's path.

    ``format="folder"``: ``OUT`` becomes a capture folder (PNG colour, 16-bit
    depth in mm) and the folder is returned; ``format="db3"``: ``OUT/capture.db3``
    (a RealSense recording) is written and returned.  ``OUT/gt/`` holds the
    ground truth either way.  ``OUT`` must be new, empty, or a previous
    phantom output (which is replaced); anything else is refused.  ``poses``
    (``T_world_camera`` per frame) replaces the default arc; ``phantom_extra``
    is merged into the ground truth's ``phantom`` entry (a family member's seed).
    """
    from ..sources.folder import write_capture_folder
    from .source import render_phantom

    if format not in FORMATS:
        raise InputError(f"phantom format {format!r}: expected one of {', '.join(FORMATS)}")
    spec = get_preset(preset)
    out = Path(out)
    prepare_output(out)

    def sub(lo: float, hi: float):
        return None if progress is None else (lambda msg, f: progress(msg, lo + (hi - lo) * f))

    pc = render_phantom(spec, frames=frames, seed=seed, skin=skin, markers=markers, progress=sub(0.0, 0.8), poses=poses)
    if phantom_extra:
        pc.gt.measurements["phantom"].update(phantom_extra)
    cap = pc.capture
    if progress:
        progress("writing the capture", 0.8)
    if format == "folder":
        write_capture_folder(cap, out, color_ext=".png", masks=False)
        result = out
    else:
        from ..sources.realsense import write_recording

        result = out / "capture.db3"
        write_recording(cap, result)
    if progress:
        progress("writing the ground truth", 0.9)
    write_ground_truth(out / "gt", pc.gt, [f.name for f in cap.frames])
    if progress:
        progress("done", 1.0)
    return result


def read_ground_truth(path: str | Path) -> PhantomGroundTruth:
    """Read a phantom's ``gt/`` back (``path``: the phantom folder, its ``gt/``, or its ``capture.db3``)."""
    p = Path(path)
    if p.is_file():
        p = p.parent
    gt_dir = p if (p / "measurements.json").is_file() else p / "gt"
    mfile = gt_dir / "measurements.json"
    if not mfile.is_file():
        raise CaptureError(f"{p}: no phantom ground truth (expected {mfile})")
    try:
        meas = json.loads(mfile.read_text())
        preset = meas["phantom"]["preset"]
    except (ValueError, KeyError, TypeError) as exc:
        raise CaptureError(f"{mfile}: not a phantom's ground-truth measurements ({exc!r})") from exc
    poses = read_gt_poses(gt_dir / "poses.txt")
    masks = {}
    mdir = gt_dir / "masks"
    for i, f in enumerate(sorted(mdir.glob("*.png"))):
        masks[i] = read_mask(f)
    if "family_seed" in meas["phantom"]:
        spec = spec_of(int(meas["phantom"]["family_seed"]))
    else:
        spec = get_preset(preset)
    return PhantomGroundTruth(
        spec=spec,
        masks=masks,
        T_world_camera=poses,
        surface=Mesh.load_ply(gt_dir / "surface.ply", frame="world"),
        wound_bed=Mesh.load_ply(gt_dir / "wound_bed.ply", frame="world"),
        measurements=meas,
    )


def write_member(
    out: str | Path,
    seed: int,
    *,
    frames: int | None = None,
    markers: bool = True,
    skin: str | None = None,
    format: str = "folder",
    progress=None,
) -> Path:
    """Render family member ``seed`` and write it like ``write_phantom`` plus ``gt/family.json``."""
    m = draw_member(seed, frames=frames)
    tone = m.skin_tone if skin is None else skin
    fam = params_json(m, tone)
    path = write_phantom(
        out,
        preset=m.spec,
        frames=m.frames,
        seed=m.seed,
        skin=tone,
        markers=markers,
        format=format,
        progress=progress,
        poses=m.poses,
        phantom_extra={"family_seed": m.seed, "family": fam},
    )
    write_json(Path(out) / "gt" / "family.json", fam)
    return path
