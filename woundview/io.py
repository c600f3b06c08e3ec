"""Small file helpers: atomic writes and image reading with one BGR→RGB conversion.

OpenCV reads and writes BGR; every image inside woundview is RGB.  The
conversion happens here, once, at the file boundary.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .errors import CaptureError


def fsync_dir(path: Path) -> None:
    """``fsync`` a folder, so a new or renamed entry in it survives power loss (skipped where it cannot be done)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # some file systems (and Windows) cannot open a directory
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: Path, write: Callable[[BinaryIO], object], *, open_new=None) -> None:
    """Write ``path`` so that a crash leaves either the old file or the new one, never half of it.

    ``write(fh)`` writes the content into ``name.tmp`` beside it, which is flushed, ``fsync``-ed and renamed over
    ``path`` with ``os.replace``; then the folder is ``fsync``-ed.  ``open_new(tmp)`` opens the temporary file
    (default ``open(tmp, "wb")``; the records store passes one that sets its file mode from the start).
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with (open_new or _open_wb)(tmp) as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def _open_wb(path: Path) -> BinaryIO:
    return open(path, "wb")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """:func:`atomic_write` of ``data``, creating the folder if needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fh.write(data))


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` for NumPy scalars and arrays and paths (everything else is an error)."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(Path(path), (json.dumps(obj, indent=2, default=json_default) + "\n").encode())


def read_color(path: Path) -> np.ndarray:
    """Read a colour image as uint8 H×W×3 **RGB**."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise CaptureError(f"{path}: not a readable image")
    return rgb_from_bgr(img)


def write_color(path: Path, rgb: np.ndarray) -> None:
    import cv2

    ext = Path(path).suffix.lower() or ".png"
    data = encode_color(rgb, ext, [cv2.IMWRITE_JPEG_QUALITY, 95] if ext in (".jpg", ".jpeg") else [])
    if data is None:
        raise CaptureError(f"{path}: could not encode image")
    atomic_write_bytes(Path(path), data)


def read_depth_u16(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CaptureError(f"{path}: not a readable depth image")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise CaptureError(
            f"{path}: expected a single-channel 16-bit depth PNG, got {img.dtype} with shape {img.shape}"
        )
    return img


def write_depth_u16(path: Path, depth_units: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", depth_units.astype(np.uint16))
    if not ok:
        raise CaptureError(f"{path}: could not encode depth image")
    atomic_write_bytes(Path(path), buf.tobytes())


def read_mask(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a mask PNG (any non-zero pixel is wound) as bool H×W."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CaptureError(f"{path}: not a readable mask image")
    if img.ndim == 3:
        img = img.max(axis=2)
    if shape is not None and img.shape != tuple(shape):
        raise CaptureError(
            f"{path}: mask is {img.shape[1]}x{img.shape[0]}, expected {shape[1]}x{shape[0]} like its frame"
        )
    return img > 0


def write_mask(path: Path, mask: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    if not ok:
        raise CaptureError(f"{path}: could not encode mask")
    atomic_write_bytes(Path(path), buf.tobytes())


def write_poses(path: Path, rows: list[tuple[int, np.ndarray]]) -> None:
    """``poses.txt``: one line per pose — an integer id, then the 16 numbers of the 4×4 row by row."""
    lines = [f"{i} " + " ".join(f"{v:.9g}" for v in np.asarray(T, float).reshape(-1)) for i, T in rows]
    atomic_write_bytes(Path(path), ("\n".join(lines) + "\n").encode())


def read_poses(path: Path) -> list[tuple[int, np.ndarray]]:
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 17:
            raise CaptureError(f"{path}:{n}: expected an id and 16 numbers, got {len(parts)} fields")
        try:
            out.append((int(parts[0]), np.array([float(v) for v in parts[1:]]).reshape(4, 4)))
        except ValueError as exc:
            raise CaptureError(f"{path}:{n}: {exc}") from exc
    return out


def write_keyframe_images(keyframes, intrinsics, out_dir: Path) -> dict[str, Path]:
    """Each keyframe's colour image as ``keyframes/<frame>.jpg`` beside ``masks/``, and the camera as
    ``keyframes/camera.json``, so a reopened result shows them."""
    import cv2

    folder = Path(out_dir) / "keyframes"
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "camera.json", intrinsics.to_open3d_json())  # read back by read_intrinsics_json
    out = {"keyframes/camera.json": folder / "camera.json"}
    for kf in keyframes:
        if kf.color is None:
            continue
        p = folder / f"{int(kf.index):06d}.jpg"
        if not cv2.imwrite(
            str(p), cv2.cvtColor(np.ascontiguousarray(kf.color), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90]
        ):
            raise CaptureError(f"{p}: could not write the keyframe image")
        out[f"keyframes/{p.name}"] = p
    return out


# ----------------------------------------------------------------------------- colour (docs/conventions.md)
# Images are RGB inside woundview; OpenCV's BGR exists only here, where files are read and written.


def rgb_from_bgr(bgr: np.ndarray) -> np.ndarray:
    """An OpenCV-decoded H×W×3 BGR image as RGB (uint8 stays uint8)."""
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(bgr), cv2.COLOR_BGR2RGB)


def encode_color(rgb: np.ndarray, ext: str = ".png", params: list[int] | None = None) -> bytes | None:
    """An RGB image encoded as ``ext`` (".png", ".jpg"); None if OpenCV cannot encode it."""
    import cv2

    ok, buf = cv2.imencode(ext, cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR), params or [])
    return buf.tobytes() if ok else None


def grey(rgb: np.ndarray) -> np.ndarray:
    """Luma (OpenCV's RGB → grey weights) of an RGB image, same dtype."""
    import cv2

    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def lab8(rgb: np.ndarray) -> np.ndarray:
    """OpenCV's 8-bit CIELAB of a uint8 RGB image (L·255/100, a+128, b+128), as float64."""
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8), cv2.COLOR_RGB2LAB).astype(np.float64)


def lab(rgb01: np.ndarray) -> np.ndarray:
    """CIELAB (L 0–100) of float RGB in 0..1 (D65), float32: colour differences in ΔE."""
    import cv2

    return cv2.cvtColor(np.asarray(rgb01, np.float32), cv2.COLOR_RGB2LAB)
