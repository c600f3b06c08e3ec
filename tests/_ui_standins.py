"""Small stand-ins for the UI tests: a synthetic RGB-D source and a pipeline with an analytic answer.

The scene is a flat plane at ``PLANE_Z_M`` facing the camera with a red disk
of radius ``DISK_R_M`` (the "wound").  The stand-in pipeline measures the
wound from its keyframe masks: area = pixels × (z/f)², so a correction that
adds or removes mask pixels changes the area by a known amount.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from woundview.types import CameraIntrinsics, Measurements, Mesh, Quality, RGBDFrame
from woundview.ui.controller import KeyframeImage, ResultView

PLANE_Z_M = 0.3
DISK_R_M = 0.02
K = CameraIntrinsics(160, 120, 150.0, 150.0, 79.5, 59.5)


def disk_mask(intr: CameraIntrinsics = K, r_m: float = DISK_R_M, z_m: float = PLANE_Z_M) -> np.ndarray:
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    x = (u - intr.cx) / intr.fx * z_m
    y = (v - intr.cy) / intr.fy * z_m
    return x * x + y * y <= r_m * r_m


def synthetic_frame(index: int, intr: CameraIntrinsics = K) -> RGBDFrame:
    rng = np.random.default_rng(index)
    color = np.full((intr.height, intr.width, 3), (225, 190, 170), np.uint8)
    color = (color.astype(np.int16) + rng.integers(-6, 7, color.shape)).clip(0, 255).astype(np.uint8)
    color[disk_mask(intr)] = (170, 40, 40)
    depth = np.full((intr.height, intr.width), PLANE_Z_M, np.float32)
    return RGBDFrame(color, depth, index=index)


class SyntheticSource:
    kind = "phantom"  # a replay: its sweep has a start and an end

    def __init__(self, frames: int = 12, realtime: bool = True, loop: bool = True, fps: float = 30.0) -> None:
        self.frame_count = frames
        self.realtime, self.loop, self.fps = realtime, loop, fps
        self.intrinsics = K
        self.metadata = {"source": "synthetic test plane"}
        self._frames = [synthetic_frame(i) for i in range(frames)]

    def __iter__(self):
        t0 = time.monotonic()
        n = 0
        while True:
            for f in self._frames:
                if self.realtime:
                    delay = t0 + n / self.fps - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                n += 1
                yield RGBDFrame(f.color.copy(), f.depth_m.copy(), index=f.index)
            if not self.loop:
                return

    def close(self) -> None:
        pass


@dataclass
class StandinResult:
    measurements: Measurements
    masks: dict[int, np.ndarray]
    frames: list[RGBDFrame]
    intrinsics: CameraIntrinsics
    bed: int = 0
    head_angle_rad: float = 0.0
    written: list[Path] = field(default_factory=list)

    def write(self, out_dir: Path) -> None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "measurements.json").write_text(self.measurements.to_json())
        self.written.append(out_dir)


def _measure_masks(masks: dict[int, np.ndarray], intr: CameraIntrinsics) -> Measurements:
    px_area_m2 = (PLANE_Z_M / intr.fx) * (PLANE_Z_M / intr.fy)
    areas = [float(m.sum()) * px_area_m2 for m in masks.values()]
    a = float(np.mean(areas)) if areas else 0.0
    q = Quality()
    if a == 0:
        q.downgrade("rejected", "no wound pixels in any keyframe")
    r = np.sqrt(a / np.pi)
    return Measurements(
        perimeter_mm=2 * np.pi * r * 1e3,
        area_mm2=a * 1e6,
        length_mm=2 * r * 1e3,
        width_mm=2 * r * 1e3,
        max_depth_mm=0.0,
        mean_depth_mm=0.0,
        volume_mm3=0.0,
        uncertainty={"area_mm2": 0.05 * a * 1e6},
        quality=q,
    )


def standin_measure(capture, *, masks=None, progress=None) -> StandinResult:
    frames = capture.frames
    keyframes = [frames[i] for i in np.linspace(0, len(frames) - 1, min(3, len(frames))).astype(int)]
    if masks is None:
        masks = {f.index: (f.color[..., 0] > 150) & (f.color[..., 1] < 90) for f in keyframes}
    for i, stage in enumerate(("keyframes", "registration", "meshing", "transfer", "measurement")):
        if progress:
            progress(stage, (i + 1) / 5)
    return StandinResult(_measure_masks(masks, capture.intrinsics), masks, keyframes, capture.intrinsics)


def standin_remeasure(result: StandinResult, *, masks=None, bed=None, head_angle_rad=None) -> StandinResult:
    new_masks = {**result.masks, **masks} if masks is not None else result.masks  # as pipeline.remeasure
    return StandinResult(
        _measure_masks(new_masks, result.intrinsics),
        dict(new_masks),
        result.frames,
        result.intrinsics,
        result.bed if bed is None else bed,
        result.head_angle_rad if head_angle_rad is None else head_angle_rad,
    )


def plane_mesh(intr: CameraIntrinsics = K, z: float = PLANE_Z_M) -> Mesh:
    w, h = intr.width * z / intr.fx, intr.height * z / intr.fy
    xs, ys = np.linspace(-w / 2, w / 2, 21), np.linspace(-h / 2, h / 2, 17)
    X, Y = np.meshgrid(xs, ys)
    V = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    faces = []
    for j in range(len(ys) - 1):
        for i in range(len(xs) - 1):
            a = j * len(xs) + i
            faces += [[a, a + 1, a + len(xs)], [a + 1, a + len(xs) + 1, a + len(xs)]]
    return Mesh(V, np.array(faces), np.full((len(V), 3), 210, np.uint8))


def standin_view(result: StandinResult) -> ResultView:
    mesh = plane_mesh(result.intrinsics)
    centres = mesh.vertices_m[mesh.faces].mean(1)
    labels = np.hypot(centres[:, 0], centres[:, 1]) <= DISK_R_M
    t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    loop = np.stack([DISK_R_M * np.cos(t), DISK_R_M * np.sin(t), np.full_like(t, PLANE_Z_M - 1e-4)], 1)
    kfs = [KeyframeImage(f.index, f.color, f.depth_m, result.masks.get(f.index), np.eye(4)) for f in result.frames]
    m = result.measurements
    r = (m.length_mm or 0) / 2e3
    return ResultView(
        m,
        mesh,
        labels,
        [loop],
        np.array([[0, -r, PLANE_Z_M], [0, r, PLANE_Z_M]]),
        np.array([[-r, 0, PLANE_Z_M], [r, 0, PLANE_Z_M]]),
        kfs,
        result.intrinsics,
        n_beds=2,
        bed=result.bed,
        head_angle_rad=result.head_angle_rad,
    )


def standin_load(folder: Path) -> StandinResult:
    import json

    d = json.loads((Path(folder) / "measurements.json").read_text())
    m = Measurements(
        **{
            k: d[k]
            for k in (
                "perimeter_mm",
                "area_mm2",
                "length_mm",
                "width_mm",
                "max_depth_mm",
                "mean_depth_mm",
                "volume_mm3",
            )
        },
        quality=Quality.from_dict(d["quality"]),
    )
    f = synthetic_frame(0)
    return StandinResult(m, {0: disk_mask()}, [f], K)


PATIENT = "P-7731"
WOUND = "sacrum-9"


def saved_visit(data: Path) -> None:
    """A store in ``data`` holding one saved visit of PATIENT and the accounts nurse1 (2468) and dr.b (1357)."""
    from woundview.ui.records import AppRecords

    records = AppRecords.open(data)
    try:
        c = standin_controller(data, records)
        assert c.start_capture("tablet").ok
        for i in list(range(12)) + [0]:
            c.on_frame(synthetic_frame(i))
        actor, _ = records.sign_in("nurse1", "2468", "127.0.0.1")  # the first account: an admin
        records.add_operator("dr.b", "1357", "clinician", actor)
        assert c.save(PATIENT, WOUND, actor=actor).ok
    finally:
        records.close()


def standin_controller(data_dir: Path, records=None, *, replay: bool = True, max_frames: int = 12):
    """An AppController on the stand-in pipeline (camera K), its background work run inline."""
    from woundview.ui.controller import AppController, CaptureConfig

    return AppController(
        measure=standin_measure,
        view=standin_view,
        remeasure=standin_remeasure,
        load=standin_load,
        data_dir=data_dir,
        intrinsics=K,
        replay=replay,
        capture=CaptureConfig(max_frames=max_frames),
        background=lambda fn: fn(),
        records=records,
    )
