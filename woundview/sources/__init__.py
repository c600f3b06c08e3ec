"""Frame sources behind one interface, chosen by one string.

``open_source(spec)`` understands:

* ``realsense`` — a live D4xx camera;
* a path to a capture folder (Open3D layout) or a ``.db3`` / ``.bag`` recording.

Every source has ``intrinsics``, ``metadata`` (a dict of strings),
``__iter__`` over :class:`~woundview.types.RGBDFrame` and ``close()``;
:func:`read_capture` collects one into a :class:`~woundview.types.Capture`.
The rendered phantom is a frame source too, but a layer above this one (it writes capture folders and
recordings): :func:`woundview.phantom.open_phantom` opens ``phantom`` / ``phantom:PRESET``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol, runtime_checkable

from ..errors import CaptureError
from ..progress import ProgressFn
from ..types import CameraIntrinsics, Capture, RGBDFrame


@runtime_checkable
class FrameSource(Protocol):
    kind: str
    intrinsics: CameraIntrinsics
    metadata: dict[str, str]

    def __iter__(self) -> Iterator[RGBDFrame]: ...

    def close(self) -> None: ...


RECORDING_SUFFIXES = (".db3", ".bag")


def open_source(spec: str | Path, *, filters: bool = True, **options) -> FrameSource:
    """Open a frame source from its CLI/UI string (see the module docstring)."""
    s = str(spec)
    if s == "realsense":
        from .realsense import LiveRealSenseSource

        return LiveRealSenseSource(filters=filters, **options)
    p = Path(s)
    if p.suffix.lower() in RECORDING_SUFFIXES:
        from .realsense import RecordingSource

        return RecordingSource(p, filters=filters, **options)
    if p.is_dir():
        from .folder import FolderSource

        return FolderSource(p, **options)
    if not p.exists():
        raise CaptureError(f"{p}: no such capture folder or recording")
    raise CaptureError(f"{p}: not a capture folder, nor a .db3/.bag recording")


def read_capture(
    source: FrameSource | str | Path, *, progress: ProgressFn | None = None, max_frames: int | None = None, **options
) -> Capture:
    """Read every frame of a source into memory."""
    own = not isinstance(source, FrameSource)
    src: FrameSource = open_source(source, **options) if own else source  # type: ignore[arg-type]
    try:
        reader = getattr(src, "read_capture", None)
        if reader is not None:
            return reader(progress=progress, max_frames=max_frames)
        frames = []
        total = getattr(src, "frame_count", None)
        for f in src:
            frames.append(f)
            if progress and total:
                progress("reading frames", len(frames) / total)
            if max_frames and len(frames) >= max_frames:
                break
        if not frames:
            raise CaptureError(f"{getattr(src, 'path', src.kind)}: the source gave no frames")
        return Capture.read_from(src, frames)
    finally:
        if own:
            src.close()
