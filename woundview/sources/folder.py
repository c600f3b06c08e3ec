"""Capture folders in Open3D's layout.

::

    CAPTURE/
      color/    *.png or *.jpg   (RGB after reading; OpenCV's BGR converted once)
      depth/    *.png            (uint16; 0 = no reading)
      camera_intrinsic.json      (Open3D PinholeCameraIntrinsic; optional "depth_scale", units per metre, default 1000)
      masks/    STEM.png         (optional; named by the colour file's stem)

Colour and depth are paired in sorted order; frame indices are 0-based in
that order.  Any other sub-folder (such as ``gt/``) is ignored.  No RealSense
filters are applied: these frames are already processed.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import CaptureError
from ..io import read_color, read_depth_u16, read_mask, write_color, write_depth_u16, write_json, write_mask
from ..types import CameraIntrinsics, Capture, RGBDFrame

log = logging.getLogger(__name__)

COLOR_EXTS = (".png", ".jpg", ".jpeg")
DEFAULT_DEPTH_SCALE = 1000.0


def read_intrinsics_json(path: Path) -> tuple[CameraIntrinsics, float]:
    """Read ``camera_intrinsic.json`` → (intrinsics, depth_scale in units per metre)."""
    if not path.is_file():
        raise CaptureError(f"{path}: missing camera intrinsics (expected Open3D's camera_intrinsic.json)")
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CaptureError(f"{path}: not valid JSON ({exc})") from exc
    try:
        w, h = int(d["width"]), int(d["height"])
        m = [float(v) for v in d["intrinsic_matrix"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise CaptureError(f"{path}: expected 'width', 'height' and a 9-number 'intrinsic_matrix' ({exc!r})") from exc
    if len(m) != 9:
        raise CaptureError(f"{path}: 'intrinsic_matrix' has {len(m)} numbers, expected 9 (column-major 3x3)")
    K = np.array(m).reshape(3, 3).T  # Open3D stores the matrix column-major
    scale = d.get("depth_scale", DEFAULT_DEPTH_SCALE)
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise CaptureError(f"{path}: 'depth_scale' must be a number of depth units per metre, got {scale!r}") from None
    if not np.isfinite(scale) or scale <= 0:
        raise CaptureError(f"{path}: 'depth_scale' must be positive (units per metre), got {scale}")
    try:
        return CameraIntrinsics.from_K(K, w, h), scale
    except Exception as exc:
        raise CaptureError(f"{path}: {exc}") from exc


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_COLOUR_TYPES = {0: "grey", 2: "RGB", 3: "palette", 4: "grey+alpha", 6: "RGBA"}


def _png_header(path: Path) -> tuple[int, int, int, int] | None:
    """(width, height, bit depth, colour type) from a PNG's IHDR chunk, None when it is not a PNG."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(26)
    except OSError:
        return None
    if len(head) < 26 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big"), head[24], head[25]


class _LazyFrame(RGBDFrame):
    """A frame of a capture folder whose images are read when first used (then kept).

    ``measure`` of a 300-frame sweep reads about 45 of its frames (the tracking chain is at most
    ``OdometryOptions.track_max_pairs`` steps, the keyframes and their candidates); reading all 300 colour +
    depth PNGs took 4.0 s of CPU (loaded), about 13 ms a frame.  A damaged image is reported (CaptureError,
    naming the file) when the frame is first used.
    """

    def __init__(self, source: FolderSource, i: int) -> None:
        self._source, self._images, self._lock = source, None, threading.Lock()
        self.index, self.timestamp_s, self.name = i, i / 30.0, source.color_files[i].stem
        self._shape = (source.intrinsics.height, source.intrinsics.width)

    def _load(self) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            if self._images is None:
                f = self._source._frame(self.index)
                self._images = (f.color, f.depth_m)
            return self._images

    @property
    def color(self) -> np.ndarray:
        return self._load()[0]

    @property
    def depth_m(self) -> np.ndarray:
        return self._load()[1]

    @property
    def shape(self) -> tuple[int, int]:
        return self._shape  # _frame refuses images of another size


class FolderSource:
    kind = "folder"

    def __init__(self, path: str | Path, *, masks: bool = True, **_ignored) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise CaptureError(f"{self.path}: not a folder")
        cdir, ddir = self.path / "color", self.path / "depth"
        for d in (cdir, ddir):
            if not d.is_dir():
                raise CaptureError(f"{self.path}: missing the '{d.name}/' folder of a capture")
        self.color_files = sorted(p for p in cdir.iterdir() if p.suffix.lower() in COLOR_EXTS)
        self.depth_files = sorted(p for p in ddir.iterdir() if p.suffix.lower() == ".png")
        if not self.color_files:
            raise CaptureError(f"{cdir}: no colour images (.png or .jpg)")
        if not self.depth_files:
            raise CaptureError(f"{ddir}: no depth images (.png)")
        if len(self.color_files) != len(self.depth_files):
            raise CaptureError(
                f"{self.path}: {len(self.color_files)} colour images but {len(self.depth_files)} "
                f"depth images; expected one depth image per colour image"
            )
        self.intrinsics, self.depth_scale = read_intrinsics_json(self.path / "camera_intrinsic.json")
        self.use_masks = masks
        self.metadata = {"source": "capture folder", "path": str(self.path)}
        dev = self.path / "device.json"
        if dev.is_file():
            try:
                self.metadata.update({str(k): str(v) for k, v in json.loads(dev.read_text()).items()})
            except (json.JSONDecodeError, AttributeError):
                log.warning("%s: unreadable device information, ignored", dev)

    @property
    def frame_count(self) -> int:
        return len(self.color_files)

    def _frame(self, i: int) -> RGBDFrame:
        cf, df = self.color_files[i], self.depth_files[i]
        color = read_color(cf)
        depth = read_depth_u16(df)
        W, H = self.intrinsics.width, self.intrinsics.height
        if color.shape[:2] != (H, W):
            raise CaptureError(f"{cf}: colour is {color.shape[1]}x{color.shape[0]}, but the intrinsics say {W}x{H}")
        if depth.shape != (H, W):
            raise CaptureError(f"{df}: depth is {depth.shape[1]}x{depth.shape[0]}, but the intrinsics say {W}x{H}")
        return RGBDFrame(
            color,
            (depth.astype(np.float32) / np.float32(self.depth_scale)),
            index=i,
            timestamp_s=i / 30.0,
            name=cf.stem,
        )

    def _check_headers(self, i: int) -> None:
        """What :meth:`_frame` would refuse, from the PNG headers alone (26 bytes a file, nothing decoded): an
        unreadable file, a depth image that is not 16-bit grey, a size other than the intrinsics'.  A JPEG
        colour image, or a PNG damaged past its header, is checked when its frame is first read."""
        W, H = self.intrinsics.width, self.intrinsics.height
        cf, df = self.color_files[i], self.depth_files[i]
        if cf.suffix.lower() == ".png":
            h = _png_header(cf)
            if h is None:
                raise CaptureError(f"{cf}: not a readable image")
            if (h[0], h[1]) != (W, H):
                raise CaptureError(f"{cf}: colour is {h[0]}x{h[1]}, but the intrinsics say {W}x{H}")
        h = _png_header(df)
        if h is None:
            raise CaptureError(f"{df}: not a readable depth image")
        if h[2] != 16 or h[3] != 0:
            raise CaptureError(
                f"{df}: expected a single-channel 16-bit depth PNG, got a {h[2]}-bit "
                f"{_PNG_COLOUR_TYPES.get(h[3], f'type-{h[3]}')} PNG"
            )
        if (h[0], h[1]) != (W, H):
            raise CaptureError(f"{df}: depth is {h[0]}x{h[1]}, but the intrinsics say {W}x{H}")

    def __iter__(self) -> Iterator[RGBDFrame]:
        for i in range(self.frame_count):
            yield self._frame(i)

    def read_masks(self, frames: list[RGBDFrame]) -> dict[int, np.ndarray]:
        mdir = self.path / "masks"
        if not (self.use_masks and mdir.is_dir()):
            return {}
        return load_masks_dir(mdir, frames)

    def read_capture(self, *, progress=None, max_frames: int | None = None) -> Capture:
        """The capture, its frames read when first used (:class:`_LazyFrame`)."""
        n = self.frame_count if max_frames is None else min(max_frames, self.frame_count)
        for i in range(n):
            self._check_headers(i)
        frames = [_LazyFrame(self, i) for i in range(n)]
        if progress:
            progress("reading frames", 1.0)
        if all(f.valid_depth_fraction() == 0 for f in frames):  # stops at the first frame with depth
            raise CaptureError(f"{self.path / 'depth'}: every depth image is all zeros (no depth readings)")
        return Capture.read_from(self, frames, depth_scale=self.depth_scale, masks=self.read_masks(frames))

    def close(self) -> None:
        pass


def load_masks_dir(mdir: Path, frames: list[RGBDFrame]) -> dict[int, np.ndarray]:
    """Masks named by each frame's ``name`` (``STEM.png``); frames without a mask file are left out."""
    mdir = Path(mdir)
    if not mdir.is_dir():
        raise CaptureError(f"{mdir}: masks folder not found")
    out = {}
    for f in frames:
        p = mdir / f"{f.name}.png"
        if p.is_file():
            out[f.index] = read_mask(p, f.shape)
    if not out:
        names = ", ".join(f"{f.name}.png" for f in frames[:2])
        raise CaptureError(f"{mdir}: no mask matches a frame (expected names like {names})")
    return out


def write_capture_folder(capture: Capture, out: Path, *, color_ext: str = ".png", masks: bool = True) -> None:
    """Write a capture in the folder layout above (depth in the capture's depth units)."""
    out = Path(out)
    (out / "color").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    for f in capture.frames:
        write_color(out / "color" / f"{f.name}{color_ext}", f.color)
        units = np.round(f.depth_m.astype(np.float64) * capture.depth_scale)
        write_depth_u16(out / "depth" / f"{f.name}.png", np.clip(units, 0, 65535).astype(np.uint16))
    intr = capture.intrinsics.to_open3d_json()
    intr["depth_scale"] = capture.depth_scale
    write_json(out / "camera_intrinsic.json", intr)
    if capture.device:
        write_json(out / "device.json", capture.device)
    if masks and capture.masks:
        for f in capture.frames:
            if f.index in capture.masks:
                write_mask(out / "masks" / f"{f.name}.png", capture.masks[f.index])
