"""The phantom as a capture in memory and as a frame source."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from ..progress import ProgressFn
from ..types import Capture, RGBDFrame
from .groundtruth import PhantomGroundTruth, measurements_json, phantom_measurements
from .render import D435_BASELINE_M, D435_DEPTH_FOCAL_PX, D435_SUBPIXEL, PhantomRenderer
from .shapes import PhantomSpec, get_preset

log = logging.getLogger(__name__)


__all__ = ["PhantomCapture", "PhantomSource", "render_phantom", "is_phantom_spec", "open_phantom"]


@dataclass
class PhantomCapture:
    """A rendered phantom sweep: the capture (masks empty) and its exact ground truth."""

    capture: Capture
    gt: PhantomGroundTruth


def _device_info(spec: PhantomSpec, r: PhantomRenderer) -> dict[str, str]:
    return {
        "name": "woundview synthetic phantom (D435-like)",
        "preset": spec.name,
        "description": spec.description,
        "seed": str(r.seed),
        "skin_tone": r.tone,
        "markers": "ArUco DICT_4X4_50 ids 0,1, 13 mm" if r.markers else "none",
        "depth_noise": (
            f"sigma_z = z^2*{D435_SUBPIXEL}/({D435_DEPTH_FOCAL_PX:g}*{D435_BASELINE_M:g}) m, half of "
            f"the variance correlated (1.5 px), 1 mm units, 1 % dropouts, none beyond 75 deg incidence"
        ),
    }


def _surface_box(spec: PhantomSpec, margin_m: float = 0.02) -> tuple[float, float, float, float]:
    """The part of the rendered surface kept as ground truth: the finely meshed zone plus 20 mm."""
    u0, u1, v0, v1 = spec.fine_zone_uv()
    return u0 - margin_m, u1 + margin_m, v0 - margin_m, v1 + margin_m


def _ground_truth(r: PhantomRenderer, masks: dict[int, np.ndarray]) -> PhantomGroundTruth:
    spec = r.spec
    _, beds, outline = phantom_measurements(spec)
    meas = measurements_json(
        spec,
        r.poses,
        phantom={"preset": spec.name, "seed": r.seed, "skin": r.tone, "markers": r.markers, "frames": r.n_frames},
    )
    return PhantomGroundTruth(
        spec=spec,
        masks=masks,
        T_world_camera=[p.copy() for p in r.poses],
        surface=r.surface.to_mesh(r.vertex_colors(), _surface_box(spec)),
        wound_bed=beds[0],
        measurements=meas,
        other_beds=list(beds[1:]),
        outline_world=outline,
    )


def render_phantom(
    preset: str | PhantomSpec = "pis4",
    *,
    frames: int = 40,
    seed: int = 0,
    skin: str = "medium",
    markers: bool = True,
    width: int = 640,
    height: int = 480,
    progress: ProgressFn | None = None,
    poses: list[np.ndarray] | None = None,
) -> PhantomCapture:
    """Render a phantom sweep of ``frames`` frames with its ground truth.

    ``preset`` names a :data:`~woundview.phantom.PRESETS` entry (or is a
    :class:`PhantomSpec`); ``seed`` drives the camera path, noise and texture
    (the wound's shape — and so the measurements — belong to the preset);
    ``skin`` is ``light``, ``medium`` or ``dark``; ``poses`` (``T_world_camera``
    per frame) replaces the default hand-held arc.  The capture's masks are
    empty: the ground-truth masks are in ``gt.masks``.
    """
    spec = get_preset(preset)
    t0 = time.perf_counter()
    if progress:
        progress("building the phantom", 0.0)
    r = PhantomRenderer(
        spec, frames=frames, seed=seed, skin=skin, markers=markers, width=width, height=height, poses=poses
    )
    out, masks = [], {}
    for i in range(r.n_frames):
        f, m = r.render(i)
        out.append(f)
        masks[i] = m
        if progress:
            progress("rendering frames", (i + 1) / r.n_frames)
    log.info("phantom %s: %d frames rendered in %.1f s", spec.name, r.n_frames, time.perf_counter() - t0)
    cap = Capture(
        out,
        r.intrinsics,
        source_kind="phantom",
        source_path=f"phantom:{spec.name}",
        depth_scale=1000.0,
        device=_device_info(spec, r),
    )
    return PhantomCapture(cap, _ground_truth(r, masks))


class PhantomSource:
    """Frame source of a rendered phantom sweep (``open_phantom("phantom:pis4")``).

    Frames are rendered as they are iterated.  ``realtime=True`` paces the
    iteration at 30 frames a second (a live demo); ``loop=True`` repeats the
    sweep forever (frame indices keep counting; rendered frames are kept so
    later passes cost nothing, up to about 600 MB).  ``gt`` gives the ground
    truth (its masks are rendered on first use).
    """

    kind = "phantom"
    fps = 30.0
    _cache_limit_bytes = 600 * 2**20

    def __init__(
        self,
        preset: str | PhantomSpec = "pis4",
        *,
        frames: int = 40,
        seed: int = 0,
        skin: str = "medium",
        markers: bool = True,
        realtime: bool = False,
        loop: bool = False,
        width: int = 640,
        height: int = 480,
        poses: list[np.ndarray] | None = None,
        **_ignored,
    ) -> None:
        self.spec = get_preset(preset)
        self._r = PhantomRenderer(
            self.spec, frames=frames, seed=seed, skin=skin, markers=markers, width=width, height=height, poses=poses
        )
        self.intrinsics = self._r.intrinsics
        self.metadata = _device_info(self.spec, self._r)
        self.realtime, self.loop = bool(realtime), bool(loop)
        self.path = f"phantom:{self.spec.name}"
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._masks: dict[int, np.ndarray] = {}
        self._gt: PhantomGroundTruth | None = None
        self._closed = False

    @property
    def frame_count(self) -> int:
        return self._r.n_frames

    def _frame(self, i: int) -> RGBDFrame:
        if i in self._cache:
            c, d = self._cache[i]
            return RGBDFrame(c.copy(), d.astype(np.float32) / np.float32(1000.0), index=i, timestamp_s=i / self.fps)
        f, m = self._r.render(i)
        self._masks[i] = m
        per = f.color.nbytes + f.depth_m.size * 2
        if self.loop and (len(self._cache) + 1) * per <= self._cache_limit_bytes:
            self._cache[i] = (f.color, np.round(f.depth_m * 1000).astype(np.uint16))
        return f

    def __iter__(self) -> Iterator[RGBDFrame]:
        n = self.frame_count
        k = 0
        start = time.monotonic()
        while not self._closed:
            i = k % n
            f = self._frame(i)
            if k >= n:  # a later pass of a looping sweep: indices and timestamps keep counting
                f = RGBDFrame(f.color, f.depth_m, index=k, timestamp_s=k / self.fps, name=f"{k:06d}")
            if self.realtime:
                delay = start + k / self.fps - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            yield f
            k += 1
            if k >= n and not self.loop:
                return

    def read_capture(self, progress: ProgressFn | None = None, max_frames: int | None = None) -> Capture:
        n = self.frame_count if max_frames is None else max(1, min(int(max_frames), self.frame_count))
        frames = []
        for i in range(n):
            frames.append(self._frame(i))
            if progress:
                progress("rendering frames", (i + 1) / n)
        return Capture.read_from(self, frames, path=self.path, depth_scale=1000.0)

    @property
    def gt(self) -> PhantomGroundTruth:
        if self._gt is None:
            for i in range(self.frame_count):
                if i not in self._masks:
                    self._masks[i] = self._r.mask(i)
            self._gt = _ground_truth(self._r, dict(sorted(self._masks.items())))
        return self._gt

    def close(self) -> None:
        self._closed = True
        self._cache.clear()


def is_phantom_spec(spec: str) -> bool:
    """Whether a source string (``serve --source``) names the phantom: ``phantom`` or ``phantom:PRESET``."""
    return spec == "phantom" or spec.startswith("phantom:")


def open_phantom(spec: str, **options) -> PhantomSource:
    """The phantom source a ``phantom`` / ``phantom:PRESET`` string names (pis4 when no preset is given)."""
    if not is_phantom_spec(spec):
        raise ValueError(f"{spec!r}: not a phantom source string (phantom or phantom:PRESET)")
    return PhantomSource(spec.split(":", 1)[1] if ":" in spec else "pis4", **options)
