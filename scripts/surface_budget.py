"""Where a measured wound-bed area goes wrong: the surface, the labels, or the boundary.

For each phantom (a preset, or a vertical-rim bed built here), ``measure`` runs with the
ground-truth masks, then the measured bed is split against the analytic outline:

* surface term  = area of the mesh's faces whose centre lies inside the true outline
  (mapped to skin coordinates with the true reference pose) − the true area: what the
  surface alone loses or adds, were the labels perfect;
* label term    = (labelled faces outside the outline) − (faces inside it not labelled):
  what the label transfer (and the bed's hole filling) moves;
* the two sum to the measured error.

Not part of the tests (a diagnosis; it renders each phantom, ~1 min a case loaded):

    python scripts/surface_budget.py --cases leg4,sd,pis4,heel,flat,flat5 [--mesher bspline] [--frames 40]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from woundview.phantom import PRESETS, PhantomSpec, Skin, WoundBed, render_phantom
from woundview.types import apply


@dataclasses.dataclass(frozen=True)
class RimBed(WoundBed):
    """A bed whose wall meets the skin vertically: depth · (1 − s²)^p · g (p < 1), the family's rim profile."""

    rim_power: float = 0.5

    def depth(self, u, v):
        s = self.radius_s(u, v)
        inside = s < 1.0
        prof = np.clip(1.0 - np.minimum(s, 1.0) ** 2, 0.0, None) ** self.rim_power
        return np.where(inside, self.depth_m * prof * self.floor_factor(u, v), 0.0)


HARM = ((2, 0.05, 0.4), (3, 0.04, 1.9), (5, 0.02, 0.7))


def custom_cases() -> dict[str, PhantomSpec]:
    out = {}
    # a stage-4 pressure injury on a leg: 6 mm deep, walls meeting the skin vertically
    bed = RimBed(
        semi_axes_m=(0.016, 0.011),
        angle_rad=np.deg2rad(10),
        depth_m=0.006,
        harmonics=HARM,
        rim_power=0.5,
        tilt=(0.05, -0.05),
        slough_fraction=0.3,
    )
    out["leg4"] = PhantomSpec(
        "leg4",
        "vertical-rim bed 32x22 mm, 6 mm deep, on a leg (R 60 mm)",
        Skin("cylinder", radius_m=0.06, axis="head", half_u_m=0.25, half_v_m=0.25),
        (bed,),
        markers_uv_m=((0.0, 0.032), (0.0, -0.032)),
    )
    # a 5 mm deep vertical-rim wound on flat skin
    bed = RimBed(
        semi_axes_m=(0.013, 0.009),
        angle_rad=np.deg2rad(-15),
        depth_m=0.005,
        harmonics=HARM[:2],
        rim_power=0.6,
        slough_fraction=0.2,
    )
    out["flat5"] = PhantomSpec(
        "flat5",
        "vertical-rim bed 26x18 mm, 5 mm deep, flat skin",
        Skin("flat"),
        (bed,),
        markers_uv_m=((0.0, 0.028), (0.0, -0.028)),
    )
    # a bowl-profile bed on a thin limb (R 45 mm), p = 0.8 rim: a steeper but not vertical case
    bed = RimBed(
        semi_axes_m=(0.022, 0.012),
        angle_rad=np.deg2rad(80),
        depth_m=0.008,
        harmonics=HARM,
        rim_power=0.8,
        slough_fraction=0.3,
    )
    out["arm8"] = PhantomSpec(
        "arm8",
        "rim p=0.8 bed 44x24 mm, 8 mm deep, on a limb (R 45 mm)",
        Skin("cylinder", radius_m=0.045, axis="head", half_u_m=0.25, half_v_m=0.25),
        (bed,),
        markers_uv_m=((0.0, 0.034), (0.0, -0.034)),
    )
    return out


def skin_coords(skin: Skin, p: np.ndarray) -> np.ndarray:
    """World points → skin coordinates (u, v) (the inverse of Skin.point for h ≈ 0)."""
    if skin.kind == "flat":
        return p[:, :2]
    R = skin.radius_m
    if skin.axis == "head":
        return np.stack([R * np.arctan2(p[:, 0], p[:, 2] + R), p[:, 1]], axis=1)
    return np.stack([p[:, 0], R * np.arctan2(p[:, 1], p[:, 2] + R)], axis=1)


def budget(spec: PhantomSpec, *, frames: int, mesher: str, seed: int = 0, frame_ids=None) -> dict:
    from woundview.pipeline.measure import MeasureConfig, run_measure
    from woundview.pipeline.reconstruct import ReconstructConfig

    pc = render_phantom(spec, frames=frames, seed=seed)
    gt = pc.gt
    rc = ReconstructConfig(mesher=mesher, frame_ids=frame_ids)
    t0 = time.process_time()
    res = run_measure(pc.capture, MeasureConfig(reconstruct=rc), masks=gt.masks)
    cpu = time.process_time() - t0
    m = res.measurements
    tm = gt.measurements
    out = {"case": spec.name, "cpu_s": round(cpu, 2), "status": m.quality.status}
    if res.rejected:
        out["reason"] = m.quality.reasons
        return out
    mesh = res.reconstruction.mesh
    T_world_ref = gt.T_world_camera[res.reconstruction.reference_frame]
    cen = apply(T_world_ref, mesh.vertices_m[mesh.faces].mean(axis=1))
    uv = skin_coords(spec.skin, cen)
    inside = spec.main_bed.radius_s(uv[:, 0], uv[:, 1]) < 1.0
    areas = mesh.face_areas_m2() * 1e6
    bed = res.outcome.bed_faces
    a_true = tm["area_mm2"]
    a_surf = float(areas[inside].sum())
    fp = float(areas[bed & ~inside].sum())
    fn = float(areas[inside & ~bed].sum())
    byq = m.quality.by_measure or {}
    for k in ("area_mm2", "volume_mm3", "max_depth_mm", "perimeter_mm"):
        out[k] = {
            "true": round(tm[k], 3),
            "measured": round(getattr(m, k), 3),
            "sigma": round(m.uncertainty.get(k, float("nan")), 3),
            "status": byq[k].status if k in byq else m.quality.status,
        }
    out["area_err_pct"] = round(100 * (m.area_mm2 / a_true - 1), 2)
    out["surface_term_pct"] = round(100 * (a_surf / a_true - 1), 2)
    out["label_fp_pct"] = round(100 * fp / a_true, 2)
    out["label_fn_pct"] = round(-100 * fn / a_true, 2)
    out["volume_err_pct"] = round(100 * (m.volume_mm3 / tm["volume_mm3"] - 1), 2) if tm["volume_mm3"] > 0 else None
    out["max_depth_err_mm"] = round(m.max_depth_mm - tm["max_depth_mm"], 3)
    out["perimeter_err_pct"] = round(100 * (m.perimeter_mm / tm["perimeter_mm"] - 1), 2)
    out["steep_fraction_mesh"] = (m.extra.get("bed") or {}).get("steep_wall_fraction")
    out["rim_steepness"] = res.reconstruction.to_json().get("rim_steepness")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="leg4,sd,pis4,heel,flat,flat5")
    ap.add_argument("--mesher", default="bspline")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frame-ids", default=None)
    args = ap.parse_args(argv)
    cases = {**{k: v for k, v in PRESETS.items()}, **custom_cases()}
    fids = None if args.frame_ids is None else tuple(int(x) for x in args.frame_ids.split(","))
    for name in args.cases.split(","):
        r = budget(cases[name], frames=args.frames, mesher=args.mesher, seed=args.seed, frame_ids=fids)
        print(json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
