"""Reconstruction benchmark: every registration × mesher over the phantom presets, with two yardsticks.

Like the reference paper's Tables 1–2: AD, HD, HD90 (mm) and NC of the mesh
against the phantom's ground-truth surface (raw, and AD after ICP), the worst
kept keyframe's wound-bed displacement, and seconds of registration and of
meshing.  Yardsticks in the same run:

* ``single frame`` — the reference frame alone, B-spline;
* ``open3d out of the box`` — legacy Open3D hybrid RGB-D odometry from each
  keyframe straight to the reference from the identity, untrimmed Poisson depth 9.

Registration and fusion run once per (preset, registration); each mesher then
meshes the same fused cloud.  To extend: add a function producing
:class:`BenchRow` rows for a preset and call it from :func:`run_reconstruction_benchmark`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..evaluation import evaluate_surface, pose_displacement_m
from ..meshing import MESHERS, PoissonOptions, mesh_points
from ..methods import REGISTRATION_METHODS
from ..progress import ProgressFn
from ..types import invert_rigid

PRESETS = ("pis3", "pis4", "sd", "heel", "flat")


@dataclass
class BenchRow:
    preset: str
    method: str  # "odometry + bspline", "single frame", ...
    ad_mm: float = float("nan")
    hd_mm: float = float("nan")
    hd90_mm: float = float("nan")
    nc: float = float("nan")
    ad_icp_mm: float = float("nan")
    max_disp_mm: float = float("nan")  # worst kept keyframe's bed displacement
    kept: str = ""  # "4/4"
    registration_s: float = float("nan")
    meshing_s: float = float("nan")
    note: str = ""
    extra: dict = field(default_factory=dict)


def _metrics(row: BenchRow, mesh, surf, bed) -> BenchRow:
    ev = evaluate_surface(mesh, surf, bed, icp=True)
    raw, icp = ev["raw"], ev["icp"]
    row.ad_mm, row.hd_mm, row.hd90_mm, row.nc, row.ad_icp_mm = raw.ad_mm, raw.hd_mm, raw.hd90_mm, raw.nc, icp.ad_mm
    return row


def _displacements(keyframes, gt, ref_index: int, bed_points) -> tuple[float, str]:
    T_ref_world = invert_rigid(gt.T_world_camera[ref_index])
    kept = [k for k in keyframes if k.kept]
    d = [
        pose_displacement_m(k.T_reference_keyframe, T_ref_world @ gt.T_world_camera[k.index], bed_points) for k in kept
    ]
    return 1000 * max(d), f"{len(kept)}/{len(keyframes)}"


def _legacy_odometry(capture, src_pos: int, dst_pos: int, depth_max_m: float = 3.0):
    """Open3D's legacy hybrid odometry from the identity, as the library documents it (the yardstick)."""
    from .._o3d import open3d

    o3d = open3d()
    K = capture.intrinsics
    pin = o3d.camera.PinholeCameraIntrinsic(K.width, K.height, K.fx, K.fy, K.cx, K.cy)

    def rgbd(f):
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(f.color)),
            o3d.geometry.Image(np.ascontiguousarray(f.depth_m)),
            depth_scale=1.0,
            depth_trunc=depth_max_m,
            convert_rgb_to_intensity=True,
        )

    ok, T, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
        rgbd(capture.frames[src_pos]),
        rgbd(capture.frames[dst_pos]),
        pin,
        np.eye(4),
        o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(),
        o3d.pipelines.odometry.OdometryOption(),
    )
    return bool(ok), np.asarray(T)


def legacy_keyframes(capture, positions) -> list:
    """The yardstick's registration: each keyframe against the first by legacy odometry from the identity."""
    from ..registration import KeyframeResult

    kfs = [KeyframeResult(capture.frames[positions[0]].index, np.eye(4), fitness=1.0, rmse_m=0.0, method="legacy")]
    for p in positions[1:]:
        ok, T = _legacy_odometry(capture, p, positions[0])
        k = KeyframeResult(capture.frames[p].index, T, method="legacy")
        if not ok:
            k.kept, k.reason = False, "legacy odometry reported failure"
        kfs.append(k)
    return kfs


def bench_preset(
    preset: str,
    *,
    frames: int = 40,
    seed: int = 0,
    registrations: Sequence[str] = REGISTRATION_METHODS,
    meshers: Sequence[str] = MESHERS,
    yardsticks: bool = True,
    progress: ProgressFn | None = None,
) -> list[BenchRow]:
    from ..fusion import fuse_keyframes
    from ..phantom import render_phantom
    from ..pipeline.reconstruct import ReconstructConfig, run_reconstruction

    pc = render_phantom(preset, frames=frames, seed=seed)
    cap, gt = pc.capture, pc.gt
    masks = gt.masks

    def gt_in(reference: int):
        """The ground-truth surface and bed in the camera frame of frame ``reference``."""
        T_ref_world = invert_rigid(gt.T_world_camera[reference])
        return (
            gt.surface.transformed(T_ref_world, "reference_camera"),
            gt.wound_bed.transformed(T_ref_world, "reference_camera"),
        )

    surf, bed = gt_in(0)
    rows: list[BenchRow] = []

    for reg in registrations:
        if progress:
            progress(f"{preset}: {reg}", 0.0)
        try:
            rec = run_reconstruction(cap, ReconstructConfig(registration=reg), masks=masks)
        except Exception as exc:
            rows.append(BenchRow(preset, f"{reg} (all meshers)", note=f"failed: {exc}"))
            continue
        # marker keyframe selection may move the reference off frame 0: score in the run's own frame
        r_surf, r_bed = gt_in(rec.reference_frame)
        disp, kept = _displacements(rec.keyframes, gt, rec.reference_frame, r_bed.vertices_m)
        for m in meshers:
            row = BenchRow(
                preset, f"{reg} + {m}", max_disp_mm=disp, kept=kept, registration_s=rec.timings_s["registration"]
            )
            if m == "bspline":
                mesh, row.meshing_s = rec.mesh, rec.timings_s["meshing"]
            else:
                t = time.perf_counter()
                mesh = mesh_points(rec.cloud.points_m, rec.cloud.colors, m).mesh
                row.meshing_s = time.perf_counter() - t
            rows.append(_metrics(row, mesh, r_surf, r_bed))

    if yardsticks:
        rec = run_reconstruction(cap, ReconstructConfig(frame_ids=(0,)), masks=masks)
        rows.append(
            _metrics(
                BenchRow(
                    preset,
                    "single frame (bspline)",
                    max_disp_mm=0.0,
                    kept="1/1",
                    registration_s=0.0,
                    meshing_s=rec.timings_s["meshing"],
                ),
                rec.mesh,
                surf,
                bed,
            )
        )
        from ..keyframes import select_keyframes

        pos = select_keyframes(cap, 4, masks=masks).positions
        t = time.perf_counter()
        kfs = legacy_keyframes(cap, pos)
        reg_s = time.perf_counter() - t
        row = BenchRow(preset, "open3d out of the box", registration_s=reg_s)
        kept = [k for k in kfs if k.kept]
        disp, row.kept = _displacements(kfs, gt, 0, bed.vertices_m)
        row.max_disp_mm = disp
        cloud = fuse_keyframes(cap, list(zip(pos, kfs)), masks=masks)
        t = time.perf_counter()
        mesh = mesh_points(cloud.points_m, cloud.colors, "poisson", options=PoissonOptions(depth=9, trim=False)).mesh
        row.meshing_s = time.perf_counter() - t
        rows.append(_metrics(row, mesh, surf, bed))
        del kept
    return rows


def run_reconstruction_benchmark(presets: Sequence[str] = PRESETS, **options) -> list[BenchRow]:
    rows: list[BenchRow] = []
    for p in presets:
        rows += bench_preset(p, **options)
    return rows


def format_table(rows: Sequence[BenchRow]) -> str:
    """A Markdown table (mm, seconds)."""
    head = (
        "| preset | method | AD | HD | HD90 | NC | AD after ICP | max bed disp. | kept | t reg (s) | t mesh (s) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        if r.note:
            lines.append(f"| {r.preset} | {r.method} | {r.note} |||||||||")
            continue
        lines.append(
            f"| {r.preset} | {r.method} | {r.ad_mm:.3f} | {r.hd_mm:.2f} | {r.hd90_mm:.3f} | {r.nc:.3f} | "
            f"{r.ad_icp_mm:.3f} | {r.max_disp_mm:.3f} | {r.kept} | {r.registration_s:.2f} | "
            f"{r.meshing_s:.2f} |"
        )
    return "\n".join(lines)
