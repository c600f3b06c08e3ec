"""The phantom family: wounds and sweeps drawn at random from published distributions.

Presets are five wounds we built; the family is what we did not.  Each seed
draws one member — a wound (:class:`~woundview.phantom.shapes.PhantomSpec`),
a skin tone, a hand-held sweep (``T_world_camera`` per frame) and a frame
count — from the distributions below (also in docs/phantom-family.md).
Everything drawn is in :attr:`FamilyMember.params` (JSON-able, mm and degrees
at this edge), written to ``gt/family.json`` beside the exact ground truth.

=================  ==========================================================================================
wall profile       half "rim": ``depth·(1−ρ²)^p``, p ~ U(0.35, 1) (vertical at the rim for p < 1);
                   half "bowl": ``depth·(1−ρ^q)``, q ~ U(2, 4)
long axis          log-uniform 10–120 mm (the nominal 2a of the outline)
aspect             U(1, 4); short axis = long / aspect (the nominal 2b)
outline            1 + Σ amp_k cos(kφ + phase_k): 2–5 harmonics k ∈ 2..8, amp_k ~ U(0.01, 0.08),
                   scaled so that Σ amp ≤ 0.25; orientation U(0°, 180°)
depth              U(0, min(15 mm, 0.4 × short axis)); the bed's deepest point is exactly this
floor              tilt U(−0.1, 0.1) per axis, 0–2 Gaussian bumps of ±15 %
second bed         in 20 %: 15–35 % of the main bed's size, aspect U(1, 2), beside it across the head-to-toe
                   axis, 3–8 mm from its outline, its own depth U(0, min(15, 0.4 × its short axis))
skin               flat in 25 %; else a limb (cylinder along head-to-toe) of radius U(40, 160) mm, the wounds
                   spanning at most half its circumference (else the long axis is turned along the limb, and
                   if still too wide the radius is redrawn from what fits up to 160 mm)
skin tone          light / medium / dark, a third each
distance           centre U(38, 52) cm, wandering ±3 cm, kept within 35–55 cm
sweep              a quarter each: Lissajous 1:1.5 with a random start phase; a single arch; a figure of
                   eight (Lissajous 1:2) with a random start phase; a Lissajous that starts at an extreme
                   corner; each covering ±30° both ways (horizontal and vertical tilt)
hand jitter        j ~ U(0, 1), steady → shaky: drift 0.5 + 2.5 j°, tremor 0.04 + 0.3 j° and
                   0.1 + 0.6 j mm, aim 1 + 4 j mm, roll 1 + 4 j°
frames             integer U(40, 300)
=================  ==========================================================================================

Named members: every preset (``pis3``, ``pis4``, ``sd``, ``heel``, ``flat``,
``bowl``) and ``undermined`` (an overhanging wall) keep their names; they are
drawn with the default sweep.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import InputError
from .render import _smooth_jitter, look_at
from .shapes import PRESETS, PhantomSpec, Skin, WoundBed, _markers_along_v

log = logging.getLogger(__name__)

__all__ = [
    "FamilyMember",
    "draw_member",
    "sweep_poses",
    "render_member",
    "SWEEPS",
    "RANGES",
    "member_name",
    "spec_of",
]

#: sweep kinds, drawn a quarter each
SWEEPS = ("lissajous", "arc", "figure8", "extreme")
#: the ranges every drawn parameter stays in (what the tests check; mm, degrees, cm)
RANGES = {
    "long_axis_mm": (10.0, 120.0),
    "aspect": (1.0, 4.0),
    "depth_mm": (0.0, 15.0),
    "depth_over_short_axis": (0.0, 0.4),
    "wall_p": (0.35, 1.0),
    "bowl_q": (2.0, 4.0),
    "limb_radius_mm": (40.0, 160.0),
    "distance_cm": (35.0, 55.0),
    "sweep_deg": (30.0, 30.0),
    "jitter": (0.0, 1.0),
    "frames": (40, 300),
    "harmonics_sum": (0.0, 0.25),
}
FAMILY_PREFIX = "family-"


def member_name(seed: int) -> str:
    return f"{FAMILY_PREFIX}{int(seed)}"


@dataclass
class FamilyMember:
    """One drawn member: its wound, skin tone, sweep poses (``T_world_camera``), frame count and parameters."""

    seed: int
    spec: PhantomSpec
    skin_tone: str
    poses: list[np.ndarray]
    params: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def frames(self) -> int:
        return len(self.poses)


# ----------------------------------------------------------------------------------------------------- the wound
def _draw_outline(rng: np.random.Generator) -> tuple[tuple[tuple[int, float, float], ...], float]:
    n = int(rng.integers(2, 6))
    ks = np.sort(rng.choice(np.arange(2, 9), size=n, replace=False))
    amps = rng.uniform(0.01, 0.08, size=n)
    if amps.sum() > 0.25:
        amps *= 0.25 / amps.sum()
    phases = rng.uniform(0.0, 2 * np.pi, size=n)
    return tuple((int(k), float(a), float(p)) for k, a, p in zip(ks, amps, phases)), float(amps.sum())


def _draw_floor(rng: np.random.Generator):
    tilt = (float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-0.1, 0.1)))
    bumps = []
    for _ in range(int(rng.integers(0, 3))):
        r, t = 0.5 * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
        bumps.append(
            (float(r * np.cos(t)), float(r * np.sin(t)), float(rng.uniform(0.2, 0.4)), float(rng.uniform(-0.15, 0.15)))
        )
    return tilt, tuple(bumps)


def _profile_max(bed: WoundBed) -> float:
    """max over the bed of profile × floor factor (so that depth_m can be scaled to a drawn max depth)."""
    from scipy.optimize import minimize

    s = np.linspace(0.0, 0.999, 120)
    phi = np.linspace(0.0, 2 * np.pi, 180, endpoint=False)
    S, P = np.meshgrid(s, phi, indexing="ij")
    u, v = bed.polar_uv(S.ravel(), P.ravel())
    unit = replace(bed, depth_m=1.0)
    d = unit.depth(u, v)
    k = int(np.argmax(d))
    res = minimize(
        lambda x: -float(unit.depth(x[0], x[1])),
        [u[k], v[k]],
        method="Nelder-Mead",
        options={"xatol": 1e-9, "fatol": 1e-13},
    )
    return max(float(d[k]), float(-res.fun))


def _bed(
    rng: np.random.Generator,
    center_uv,
    long_mm: float,
    aspect: float,
    depth_mm: float,
    angle: float,
    wall: str,
    exponent: float,
) -> WoundBed:
    harm, _ = _draw_outline(rng)
    tilt, bumps = _draw_floor(rng)
    a = long_mm / 2e3
    b = a / aspect
    kw = dict(
        center_uv_m=(float(center_uv[0]), float(center_uv[1])),
        semi_axes_m=(float(a), float(b)),
        angle_rad=float(angle),
        depth_m=1.0,
        harmonics=harm,
        tilt=tilt,
        bumps=bumps,
        slough_fraction=float(rng.uniform(0.1, 0.4)),
    )
    if wall == "rim":
        kw.update(wall="rim", wall_exponent=float(exponent))
    else:
        kw.update(profile_exponent=float(exponent))
    bed = WoundBed(**kw)
    if depth_mm <= 0:
        return replace(bed, depth_m=0.0)
    # scale so that the deepest point is exactly the drawn depth (the floor factor moves it by up to ~25 %)
    return replace(bed, depth_m=depth_mm / 1e3 / _profile_max(bed))


def _u_span(beds) -> float:
    lo = min(b.bounds_uv()[0] for b in beds)
    hi = max(b.bounds_uv()[1] for b in beds)
    return hi - lo


def _draw_wound(rng: np.random.Generator, seed: int) -> tuple[PhantomSpec, dict]:
    wall = "rim" if rng.random() < 0.5 else "bowl"
    exponent = float(rng.uniform(0.35, 1.0)) if wall == "rim" else float(rng.uniform(2.0, 4.0))
    long_mm = float(np.exp(rng.uniform(np.log(10.0), np.log(120.0))))
    aspect = float(rng.uniform(1.0, 4.0))
    short_mm = long_mm / aspect
    depth_mm = float(rng.uniform(0.0, min(15.0, 0.4 * short_mm)))
    angle = float(rng.uniform(0.0, np.pi))
    main = _bed(rng, (0.0, 0.0), long_mm, aspect, depth_mm, angle, wall, exponent)
    beds = [main]
    second = None
    if rng.random() < 0.2:
        f = float(rng.uniform(0.15, 0.35))
        s_long = long_mm * f
        s_aspect = float(rng.uniform(1.0, 2.0))
        s_depth = float(rng.uniform(0.0, min(15.0, 0.4 * s_long / s_aspect)))
        side = 1.0 if rng.random() < 0.5 else -1.0
        gap = float(rng.uniform(3.0, 8.0))
        dv = float(rng.uniform(-0.3, 0.3)) * long_mm / 2e3
        u0, u1, _, _ = main.bounds_uv()
        cu = (u1 if side > 0 else u0) + side * (gap / 1e3 + s_long / 2e3)
        s_wall = "rim" if rng.random() < 0.5 else "bowl"
        s_exp = float(rng.uniform(0.35, 1.0)) if s_wall == "rim" else float(rng.uniform(2.0, 4.0))
        sb = _bed(rng, (cu, dv), s_long, s_aspect, s_depth, float(rng.uniform(0, np.pi)), s_wall, s_exp)
        # keep it clear of the main outline: push it outward until its outline is > gap from the main bed's
        for _ in range(40):
            o = sb.outline_uv(360)
            if np.min(main.radius_s(o[:, 0], o[:, 1])) > 1.0 + 0.5 * gap / 1e3 / (long_mm / 2e3):
                break
            sb = replace(sb, center_uv_m=(sb.center_uv_m[0] + side * 0.001, sb.center_uv_m[1]))
        beds.append(sb)
        second = {
            "long_axis_mm": s_long,
            "aspect": s_aspect,
            "depth_mm": s_depth,
            "wall": s_wall,
            "exponent": s_exp,
            "center_uv_mm": [sb.center_uv_m[0] * 1e3, sb.center_uv_m[1] * 1e3],
        }
    limb_r = None
    turned = False
    if rng.random() < 0.25:
        skin = Skin("flat")
    else:
        limb_r = float(rng.uniform(40.0, 160.0))
        if _u_span(beds) > np.pi * limb_r / 1e3:  # wider than half the limb: lay the long axis along the limb
            turned = True
            angle = np.pi / 2 + float(rng.uniform(-0.2, 0.2))
            main = replace(main, angle_rad=angle)
            beds = [main] + beds[1:]
            need = _u_span(beds) * 1e3 / np.pi
            if need > limb_r:
                limb_r = float(rng.uniform(min(need, 160.0), 160.0))
        skin = Skin("cylinder", radius_m=limb_r / 1e3, axis="head", half_u_m=0.25, half_v_m=0.25)
    name = member_name(seed)
    desc = (
        f"family member {seed}: {long_mm:.0f}x{short_mm:.0f} mm, {depth_mm:.1f} mm deep, "
        f"{f'vertical-rim wall p={exponent:.2f}' if wall == 'rim' else f'bowl q={exponent:.2f}'}, "
        f"{'flat skin' if limb_r is None else f'limb R {limb_r:.0f} mm'}"
        f"{', a second bed' if second else ''}"
    )
    spec = PhantomSpec(name, desc, skin, tuple(beds), markers_uv_m=_markers_along_v(main))
    params = {
        "wall": wall,
        "wall_p" if wall == "rim" else "bowl_q": exponent,
        "long_axis_mm": long_mm,
        "aspect": aspect,
        "short_axis_mm": short_mm,
        "depth_mm": depth_mm,
        "depth_over_short_axis": depth_mm / short_mm,
        "angle_deg": float(np.degrees(main.angle_rad)),
        "harmonics": [list(h) for h in main.harmonics],
        "harmonics_sum": float(sum(h[1] for h in main.harmonics)),
        "tilt": list(main.tilt),
        "bumps": [list(b) for b in main.bumps],
        "second_bed": second,
        "skin": "flat" if limb_r is None else "limb",
        "limb_radius_mm": limb_r,
        "turned_along_limb": turned,
    }
    return spec, params


# ----------------------------------------------------------------------------------------------------- the sweep
def _path(
    kind: str, t: np.ndarray, phase: float, flip: tuple[float, float], swap: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Unit-amplitude horizontal/vertical tilt of a sweep kind along t in [0, 1]."""
    if kind == "lissajous":
        tt = t + phase
        h, w = np.sin(2 * np.pi * tt), np.sin(3 * np.pi * tt)
    elif kind == "arc":  # an arch: one low corner, over the top, down to the other low corner
        h, w = -np.cos(np.pi * t), 2.0 * np.sin(np.pi * t) - 1.0
    elif kind == "figure8":
        tt = t + phase
        h, w = np.sin(2 * np.pi * tt), np.sin(4 * np.pi * tt)
    elif kind == "extreme":  # starts (and ends) at a corner, the camera's most oblique view first
        h, w = np.cos(2 * np.pi * t), np.cos(3 * np.pi * t)
    else:
        raise InputError(f"sweep kind {kind!r}: expected one of {', '.join(SWEEPS)}")
    h, w = flip[0] * h, flip[1] * w
    return (w, h) if swap else (h, w)


def sweep_poses(
    n: int,
    *,
    kind: str,
    seed: int,
    phase: float = 0.0,
    flip=(1.0, 1.0),
    swap: bool = False,
    jitter: float = 0.5,
    distance_cm: float = 45.0,
    max_angle_deg: float = 30.0,
) -> list[np.ndarray]:
    """``T_world_camera`` of ``n`` frames of a family sweep over the wound at the world origin.

    The view's horizontal and vertical tilt follow the sweep kind's path
    (reaching ±``max_angle_deg``), sampled evenly along its length, plus hand
    jitter scaled by ``jitter`` (0 steady … 1 shaky); the distance wanders
    ±3 cm around ``distance_cm`` within 35–55 cm.  Image-up stays ≈ world +Y.
    """
    if n < 1:
        raise InputError(f"phantom frames: expected at least 1, got {n}")
    rng = np.random.default_rng([int(seed), 0x5EE9])
    amp = np.deg2rad(max_angle_deg)
    tt = np.linspace(0.0, 1.0, 20001)
    hh, ww = _path(kind, tt, phase, flip, swap)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(hh), np.diff(ww)))])
    t = np.interp(np.linspace(0.0, cum[-1], n) if n > 1 else [0.0], cum, tt)
    j = float(jitter)
    h0, w0 = _path(kind, t, phase, flip, swap)
    # the drift is a slow wander of the hand, so it must not push the path past the ±30° the protocol asks for
    drift = np.deg2rad(0.5 + 2.5 * j)
    h = np.clip((amp - drift) * h0 + _smooth_jitter(rng, t, drift), -amp, amp)
    w = np.clip((amp - drift) * w0 + _smooth_jitter(rng, t, drift), -amp, amp)
    mid = distance_cm / 100.0
    dist = np.clip(mid + 0.02 * np.sin(2 * np.pi * (t + rng.uniform())) + _smooth_jitter(rng, t, 0.01), 0.35, 0.55)
    roll = _smooth_jitter(rng, t, np.deg2rad(1.0 + 4.0 * j))
    aim_m = 0.001 + 0.004 * j
    aim = np.stack([_smooth_jitter(rng, t, aim_m), _smooth_jitter(rng, t, aim_m), np.zeros_like(t)], axis=1)
    trem_ang = rng.normal(0.0, np.deg2rad(0.04 + 0.3 * j), size=(n, 3))
    trem_pos = rng.normal(0.0, 0.0001 + 0.0006 * j, size=(n, 3))
    poses = []
    for i in range(n):
        hi = float(np.clip(h[i] + trem_ang[i, 0], -amp, amp))
        wi = float(np.clip(w[i] + trem_ang[i, 1], -amp, amp))
        view = np.array([np.tan(hi), np.tan(wi), 1.0])
        view /= np.linalg.norm(view)
        pos = aim[i] + dist[i] * view + trem_pos[i]
        poses.append(look_at(pos, aim[i], np.array([0.0, 1.0, 0.0]), roll[i] + trem_ang[i, 2]))
    return poses


def _draw_sweep(rng: np.random.Generator) -> dict:
    return {
        "sweep": str(SWEEPS[int(rng.integers(0, len(SWEEPS)))]),
        "phase": float(rng.uniform(0.0, 1.0)),
        "flip": [float(rng.choice([-1.0, 1.0])), float(rng.choice([-1.0, 1.0]))],
        "swap": bool(rng.random() < 0.5),
        "jitter": float(rng.uniform(0.0, 1.0)),
        "distance_cm": float(rng.uniform(38.0, 52.0)),
        "frames": int(rng.integers(40, 301)),
        "sweep_deg": 30.0,
    }


# ----------------------------------------------------------------------------------------------------- members
def draw_member(seed: int, *, frames: int | None = None) -> FamilyMember:
    """Draw family member ``seed`` (the same seed always gives the same member); ``frames`` overrides its count.

    Overriding the frame count resamples the same sweep path (same kind,
    phase, jitter and distance), so a member at 40 frames is the 300-frame
    member's sweep, sparser.
    """
    seed = int(seed)
    if frames is not None and int(frames) < 1:
        raise InputError(f"phantom frames: expected at least 1, got {frames}")
    rng = np.random.default_rng([seed, 0xFA41])
    spec, params = _draw_wound(rng, seed)
    tone = str(("light", "medium", "dark")[int(rng.integers(0, 3))])
    sw = _draw_sweep(rng)
    n = sw["frames"] if frames is None else int(frames)
    poses = sweep_poses(
        n,
        kind=sw["sweep"],
        seed=seed,
        phase=sw["phase"],
        flip=tuple(sw["flip"]),
        swap=sw["swap"],
        jitter=sw["jitter"],
        distance_cm=sw["distance_cm"],
        max_angle_deg=sw["sweep_deg"],
    )
    params = {
        "seed": seed,
        "name": spec.name,
        **params,
        "skin_tone": tone,
        **sw,
        "frames_drawn": sw["frames"],
        "frames": n,
    }
    return FamilyMember(seed, spec, tone, poses, params)


def spec_of(name_or_seed) -> PhantomSpec:
    """The wound of a named member (a preset name) or a drawn one (``family-SEED`` or an int)."""
    if isinstance(name_or_seed, (int, np.integer)):
        return draw_member(int(name_or_seed), frames=1).spec
    name = str(name_or_seed)
    if name.startswith(FAMILY_PREFIX):
        try:
            return draw_member(int(name[len(FAMILY_PREFIX) :]), frames=1).spec
        except ValueError:
            pass
    if name in PRESETS:
        return PRESETS[name]
    raise InputError(f"phantom member {name!r}: expected a preset ({', '.join(PRESETS)}) or {FAMILY_PREFIX}SEED")


def render_member(
    seed: int,
    *,
    frames: int | None = None,
    markers: bool = True,
    skin: str | None = None,
    width: int = 640,
    height: int = 480,
    progress=None,
):
    """Render family member ``seed`` → :class:`~woundview.phantom.source.PhantomCapture` (ground truth included).

    ``skin`` overrides the drawn skin tone.  The ground truth's
    ``measurements["phantom"]`` carries ``family_seed`` and the drawn parameters.
    """
    from .source import render_phantom

    m = draw_member(seed, frames=frames)
    tone = m.skin_tone if skin is None else skin
    pc = render_phantom(
        m.spec, seed=m.seed, skin=tone, markers=markers, width=width, height=height, progress=progress, poses=m.poses
    )
    pc.gt.measurements["phantom"].update({"family_seed": m.seed, "family": params_json(m, tone)})
    return pc


def params_json(m: FamilyMember, tone: str) -> dict:
    return {**m.params, "skin_tone": tone}
