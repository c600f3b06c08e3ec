"""Skin surfaces, wound outlines and depth profiles of the synthetic phantom.

Everything is a plain function of **skin coordinates** ``(u, v)`` in metres:
arc length along the skin, ``v`` toward the patient's head and ``u`` across
(to the right in an image held head-up).  The skins are developable — a plane
or a cylinder — so ``(u, v)`` are exact unrolled coordinates: a distance in
them *is* a distance along the skin, which is what the clinical length and
width are.  A point at height ``h`` along the outward skin normal is
``Skin.point(u, v, h)``; a wound bed lies at ``h = -depth(u, v)``.

World frame of every phantom: the main wound's centre on the intact skin is
the origin, the skin's outward normal there is ``+Z`` and the head direction
is ``+Y`` (so ``+X`` = ``+u`` for a skin whose axis runs head to toe).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["Skin", "WoundBed", "Overhang", "PhantomSpec", "PRESETS", "get_preset"]


@dataclass(frozen=True)
class Skin:
    """The intact skin: a plane or a cylinder, with its patch size.

    ``kind``: ``"flat"`` or ``"cylinder"``.  ``axis`` (cylinders only):
    ``"head"`` — the cylinder's axis runs head to toe (a limb, a torso: the
    skin curves across, along ``u``); ``"across"`` — the axis runs across
    (a heel: the skin curves along ``v``).  ``half_u_m``/``half_v_m`` bound the
    patch; around a cylinder it is cut at ±100° from the top so that its
    silhouette is seen against the background.
    """

    kind: Literal["flat", "cylinder"] = "flat"
    radius_m: float = float("inf")
    axis: Literal["head", "across"] = "head"
    half_u_m: float = 0.25
    half_v_m: float = 0.25

    @property
    def curvature_u(self) -> float:
        """Principal curvature (1/m) along ``u`` (positive: convex)."""
        return 1.0 / self.radius_m if self.kind == "cylinder" and self.axis == "head" else 0.0

    @property
    def curvature_v(self) -> float:
        return 1.0 / self.radius_m if self.kind == "cylinder" and self.axis == "across" else 0.0

    def extent(self) -> tuple[float, float]:
        """Half extents (u, v) of the skin patch in skin coordinates."""
        hu, hv = self.half_u_m, self.half_v_m
        if self.kind == "cylinder":
            around = self.radius_m * np.deg2rad(100.0)
            if self.axis == "head":
                hu = min(hu, around)
            else:
                hv = min(hv, around)
        return hu, hv

    def point(self, u, v, h=0.0) -> np.ndarray:
        """World points (..., 3) of skin coordinates ``(u, v)`` at height ``h`` along the outward normal."""
        u, v, h = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float), np.asarray(h, float))
        if self.kind == "flat":
            return np.stack([u, v, h], axis=-1)
        R = self.radius_m
        if self.axis == "head":
            t = u / R
            return np.stack([(R + h) * np.sin(t), v, (R + h) * np.cos(t) - R], axis=-1)
        t = v / R
        return np.stack([u, (R + h) * np.sin(t), (R + h) * np.cos(t) - R], axis=-1)

    def normal(self, u, v) -> np.ndarray:
        """Outward unit normals (..., 3) of the intact skin."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        zeros, ones = np.zeros_like(u), np.ones_like(u)
        if self.kind == "flat":
            return np.stack([zeros, zeros, ones], axis=-1)
        if self.axis == "head":
            t = u / self.radius_m
            return np.stack([np.sin(t), zeros, np.cos(t)], axis=-1)
        t = v / self.radius_m
        return np.stack([zeros, np.sin(t), np.cos(t)], axis=-1)

    def lowest_z(self) -> float:
        """The lowest world z of the patch (the background lies below it)."""
        hu, hv = self.extent()
        if self.kind == "flat":
            return 0.0
        t = (hu if self.axis == "head" else hv) / self.radius_m
        return float(self.radius_m * np.cos(min(t, np.pi)) - self.radius_m)


@dataclass(frozen=True)
class WoundBed:
    """One wound bed: an irregular star-shaped outline and a depth profile.

    The outline in the bed's own frame (``x`` along ``angle_rad`` from ``+u``,
    ``y`` 90° further) is ``(a ρ(φ) cos φ, b ρ(φ) sin φ)`` with
    ``ρ(φ) = 1 + Σ amp·cos(kφ + phase)`` over ``harmonics``.  The normalised
    radius ``s = |(x/a, y/b)| / ρ(φ)`` is 0 at the centre and 1 on the outline.
    Depth along the skin normal: ``D · (1 − s^m) · g(x, y)`` with ``m`` the
    ``profile_exponent`` (2: a paraboloid bowl; larger: steeper walls, flatter
    floor) and ``g = 1 + tilt·(x/a, y/b) + Σ bumps`` a gentle floor variation.
    With ``wall="rim"`` the profile is ``D · (1 − s²)^p · g`` instead, ``p`` the
    ``wall_exponent``: for ``p < 1`` the wall meets the skin vertically (its
    slope is infinite at ``s = 1``), the pressure-injury wall of the family.
    """

    center_uv_m: tuple[float, float] = (0.0, 0.0)
    semi_axes_m: tuple[float, float] = (0.02, 0.015)
    angle_rad: float = 0.0
    depth_m: float = 0.005
    profile_exponent: float = 2.0
    harmonics: tuple[tuple[int, float, float], ...] = ()
    tilt: tuple[float, float] = (0.0, 0.0)
    bumps: tuple[tuple[float, float, float, float], ...] = ()  # (x/a, y/b, sigma in those units, relative amp)
    slough_fraction: float = 0.25
    wall: Literal["power", "rim"] = "power"
    wall_exponent: float = 1.0  # p of the "rim" profile

    # -- outline ---------------------------------------------------------------------------------------------------
    def rho(self, phi) -> np.ndarray:
        phi = np.asarray(phi, float)
        r = np.ones_like(phi)
        for k, amp, phase in self.harmonics:
            r = r + amp * np.cos(k * phi + phase)
        return r

    def _rot(self) -> tuple[float, float]:
        return float(np.cos(self.angle_rad)), float(np.sin(self.angle_rad))

    def local(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """Skin coordinates → the bed frame (x, y) in metres."""
        c, s = self._rot()
        du = np.asarray(u, float) - self.center_uv_m[0]
        dv = np.asarray(v, float) - self.center_uv_m[1]
        return c * du + s * dv, -s * du + c * dv

    def polar_uv(self, s, phi) -> tuple[np.ndarray, np.ndarray]:
        """Normalised radius ``s`` and angle ``φ`` → skin coordinates (u, v)."""
        a, b = self.semi_axes_m
        r = np.asarray(s, float) * self.rho(phi)
        x, y = a * r * np.cos(phi), b * r * np.sin(phi)
        c, sn = self._rot()
        return self.center_uv_m[0] + c * x - sn * y, self.center_uv_m[1] + sn * x + c * y

    def outline_uv(self, n: int = 4096) -> np.ndarray:
        """``n`` points (n, 2) of the closed outline, evenly spaced in φ (not repeated at the end)."""
        phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        return np.stack(self.polar_uv(np.ones(n), phi), axis=-1)

    def radius_s(self, u, v) -> np.ndarray:
        """Normalised radius ``s`` of skin coordinates: < 1 inside the outline."""
        a, b = self.semi_axes_m
        x, y = self.local(u, v)
        xn, yn = x / a, y / b
        return np.hypot(xn, yn) / self.rho(np.arctan2(yn, xn))

    # -- depth -----------------------------------------------------------------------------------------------------
    def floor_factor(self, u, v) -> np.ndarray:
        a, b = self.semi_axes_m
        x, y = self.local(u, v)
        xn, yn = x / a, y / b
        g = 1.0 + self.tilt[0] * xn + self.tilt[1] * yn
        for bx, by, sig, amp in self.bumps:
            g = g + amp * np.exp(-((xn - bx) ** 2 + (yn - by) ** 2) / (2 * sig * sig))
        return g

    def depth(self, u, v) -> np.ndarray:
        """Depth (m) of the bed below the intact skin, along its normal; 0 outside the outline."""
        s = self.radius_s(u, v)
        inside = s < 1.0
        d = np.zeros(np.shape(s))
        if self.depth_m > 0:
            prof = self.profile(s)
            d = np.where(inside, self.depth_m * prof * self.floor_factor(u, v), 0.0)
        return d

    def profile(self, s) -> np.ndarray:
        """The depth profile (0..1) of the normalised radius (1 at the centre, 0 at and beyond the outline)."""
        s = np.minimum(np.asarray(s, float), 1.0)
        if self.wall == "rim":
            return (1.0 - s * s) ** self.wall_exponent
        return 1.0 - s**self.profile_exponent

    def bounds_uv(self, margin_m: float = 0.0) -> tuple[float, float, float, float]:
        """(u_min, u_max, v_min, v_max) of the outline plus a margin."""
        o = self.outline_uv(720)
        return (o[:, 0].min() - margin_m, o[:, 0].max() + margin_m, o[:, 1].min() - margin_m, o[:, 1].max() + margin_m)


@dataclass(frozen=True)
class Overhang:
    """An undermined wall: a lip of skin reaching in over the main bed from one side.

    In the bed's polar coordinates the lip covers ``s`` from ``1 − extent·c(φ)``
    out to the outline, ``c(φ) = cos²(π/2 · (φ − angle)/half_width)`` inside
    ``|φ − angle| < half_width`` (0 elsewhere): it is widest (``extent`` of the
    normalised radius) at ``angle_rad`` and tapers to nothing at the sides.
    Its top is the intact skin; it is ``thickness_m`` thick, with a vertical
    edge, and the bed continues underneath it to the outline.  The ground truth
    is the whole bed (the cavity); the opening is what the camera can see.
    """

    angle_rad: float = 0.0
    half_width_rad: float = np.deg2rad(70.0)
    extent: float = 0.35
    thickness_m: float = 0.0015

    def lip_start_s(self, phi) -> np.ndarray:
        """Normalised radius where the lip begins (its free edge), 1 where there is no lip."""
        dphi = np.angle(np.exp(1j * (np.asarray(phi, float) - self.angle_rad)))
        inside = np.abs(dphi) < self.half_width_rad
        c = np.where(inside, np.cos(0.5 * np.pi * dphi / self.half_width_rad) ** 2, 0.0)
        return 1.0 - self.extent * c


@dataclass(frozen=True)
class PhantomSpec:
    """A phantom preset: the skin, its wound beds (the first is the main one) and the marker places.

    ``markers_uv_m`` are the centres of ArUco markers id 0 and id 1 (DICT_4X4_50)
    in skin coordinates, on opposite sides of the main bed, laid along the
    skin's straight direction so that the paper only bends where paper can.
    ``marker_side_m`` is the black square's side measured along the skin;
    a white border of ``marker_border_m`` surrounds it.
    """

    name: str
    description: str
    skin: Skin
    beds: tuple[WoundBed, ...]
    markers_uv_m: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.04), (0.0, -0.04))
    marker_side_m: float = 0.013
    marker_border_m: float = 0.003
    fine_margin_m: float = 0.012  # the finely meshed zone reaches this far past the beds and markers
    overhang: Overhang | None = None  # an undermined wall over the main bed (rendered as a lip of skin)

    @property
    def main_bed(self) -> WoundBed:
        return self.beds[0]

    def fine_zone_uv(self) -> tuple[float, float, float, float]:
        """Skin-coordinate box meshed at sub-millimetre spacing (beds and markers with a margin)."""
        boxes = [b.bounds_uv(self.fine_margin_m) for b in self.beds]
        half = self.marker_side_m / 2 + self.marker_border_m + self.fine_margin_m
        for mu, mv in self.markers_uv_m:
            boxes.append((mu - half, mu + half, mv - half, mv + half))
        bx = np.array(boxes)
        hu, hv = self.skin.extent()
        return (max(bx[:, 0].min(), -hu), min(bx[:, 1].max(), hu), max(bx[:, 2].min(), -hv), min(bx[:, 3].max(), hv))


def _markers_along_v(bed: WoundBed, gap_m: float = 0.008, side: float = 0.013, border: float = 0.003):
    _, _, v0, v1 = bed.bounds_uv()
    off = gap_m + border + side / 2
    return ((bed.center_uv_m[0], v1 + off), (bed.center_uv_m[0], v0 - off))


def _markers_along_u(bed: WoundBed, gap_m: float = 0.006, side: float = 0.013, border: float = 0.003):
    u0, u1, _, _ = bed.bounds_uv()
    off = gap_m + border + side / 2
    return ((u0 - off, bed.center_uv_m[1]), (u1 + off, bed.center_uv_m[1]))


def _build_presets() -> dict[str, PhantomSpec]:
    out: dict[str, PhantomSpec] = {}

    # pis3: a stage-3 pressure injury over the sacrum — gently curved skin, a main bed and a small second bed.
    main = WoundBed(
        semi_axes_m=(0.019, 0.014),
        angle_rad=np.deg2rad(12),
        depth_m=0.004,
        profile_exponent=2.5,
        harmonics=((2, 0.05, 0.3), (3, 0.06, 1.1), (5, 0.03, 2.0), (7, 0.015, 0.4)),
        tilt=(0.12, -0.08),
        bumps=((0.3, -0.2, 0.35, 0.15),),
        slough_fraction=0.3,
    )
    second = WoundBed(
        center_uv_m=(0.031, -0.012),
        semi_axes_m=(0.005, 0.0038),
        angle_rad=np.deg2rad(-30),
        depth_m=0.0015,
        profile_exponent=2.0,
        harmonics=((3, 0.06, 0.5), (4, 0.04, 1.5)),
        slough_fraction=0.1,
    )
    skin = Skin("cylinder", radius_m=0.25, axis="head", half_u_m=0.25, half_v_m=0.25)
    out["pis3"] = PhantomSpec(
        "pis3",
        "stage-3 pressure injury on a gently curved sacrum (R 250 mm): "
        "a 40x27 mm main bed 4.6 mm deep and a small 10x8 mm second bed",
        skin,
        (main, second),
        markers_uv_m=_markers_along_v(main),
    )

    # pis4: a deeper, larger stage-4 pressure injury over the hip.
    main = WoundBed(
        semi_axes_m=(0.025, 0.019),
        angle_rad=np.deg2rad(-8),
        depth_m=0.009,
        profile_exponent=3.0,
        harmonics=((2, 0.06, 0.9), (3, 0.05, 2.4), (4, 0.035, 0.2), (6, 0.02, 1.7)),
        tilt=(-0.10, 0.10),
        bumps=((-0.25, 0.3, 0.3, 0.18), (0.35, -0.1, 0.25, -0.12)),
        slough_fraction=0.3,
    )
    skin = Skin("cylinder", radius_m=0.18, axis="head", half_u_m=0.25, half_v_m=0.25)
    out["pis4"] = PhantomSpec(
        "pis4",
        "stage-4 pressure injury on the hip (R 180 mm): a 53x39 mm bed 10.5 mm deep",
        skin,
        (main,),
        markers_uv_m=_markers_along_v(main),
    )

    # sd: a long, deep surgical dehiscence along an abdominal midline (head to toe).
    main = WoundBed(
        semi_axes_m=(0.0085, 0.042),
        angle_rad=np.deg2rad(4),
        depth_m=0.014,
        profile_exponent=4.0,
        harmonics=((2, 0.03, 0.0), (3, 0.04, 0.7), (5, 0.025, 2.2), (8, 0.012, 1.0)),
        tilt=(0.05, 0.15),
        bumps=((0.0, -0.4, 0.25, 0.12),),
        slough_fraction=0.35,
    )
    skin = Skin("cylinder", radius_m=0.16, axis="head", half_u_m=0.25, half_v_m=0.25)
    out["sd"] = PhantomSpec(
        "sd",
        "surgical dehiscence on the abdomen (R 160 mm): an 83x19 mm bed 15 mm deep "
        "with steep walls, along the head-to-toe direction",
        skin,
        (main,),
        markers_uv_m=_markers_along_u(main, gap_m=0.010),
    )

    # heel: a strongly curved skin (R 35 mm, curving head to toe), a shallow ulcer.
    main = WoundBed(
        semi_axes_m=(0.013, 0.011),
        angle_rad=np.deg2rad(20),
        depth_m=0.003,
        profile_exponent=2.0,
        harmonics=((2, 0.05, 1.3), (3, 0.05, 0.2), (5, 0.02, 2.9)),
        tilt=(0.1, 0.0),
        slough_fraction=0.2,
    )
    skin = Skin("cylinder", radius_m=0.035, axis="across", half_u_m=0.06, half_v_m=0.25)
    out["heel"] = PhantomSpec(
        "heel",
        "heel ulcer on strongly curved skin (R 35 mm, curving head to toe): a 27x22 mm bed 3 mm deep",
        skin,
        (main,),
        markers_uv_m=_markers_along_u(main),
    )

    # flat: an exactly elliptical, planar (superficial) bed on flat skin — area πab, perimeter of an ellipse.
    main = WoundBed(semi_axes_m=(0.025, 0.015), angle_rad=0.0, depth_m=0.0, slough_fraction=0.2)
    out["flat"] = PhantomSpec(
        "flat",
        "superficial elliptical wound on flat skin: semi-axes 25 x 15 mm, depth 0 (area = pi*a*b exactly)",
        Skin("flat"),
        (main,),
        markers_uv_m=_markers_along_v(main),
    )

    # bowl: a circular paraboloid bowl on flat skin — every measurement has a closed form.
    main = WoundBed(semi_axes_m=(0.02, 0.02), depth_m=0.006, profile_exponent=2.0, slough_fraction=0.2)
    out["bowl"] = PhantomSpec(
        "bowl",
        "circular paraboloid bowl on flat skin: radius 20 mm, 6 mm deep (closed-form area, volume pi*r^2*D/2)",
        Skin("flat"),
        (main,),
        markers_uv_m=_markers_along_v(main),
    )

    # undermined: a vertical-walled bed on flat skin with a lip of skin overhanging one side (+u, the patient's
    # left in an image held head-up: the side a sweep's horizontal tilt looks under).
    main = WoundBed(
        semi_axes_m=(0.02, 0.015),
        angle_rad=0.0,
        depth_m=0.010,
        wall="rim",
        wall_exponent=0.5,
        harmonics=((2, 0.04, 0.6), (3, 0.04, 1.9)),
        slough_fraction=0.25,
    )
    out["undermined"] = PhantomSpec(
        "undermined",
        "undermined wound on flat skin: a 40x30 mm bed 10 mm deep with "
        "vertical walls and a 1.5 mm lip of skin overhanging one side by up to "
        "35 % of its radius (measuring under it is out of scope)",
        Skin("flat"),
        (main,),
        markers_uv_m=_markers_along_v(main),
        overhang=Overhang(angle_rad=0.0),
    )
    return out


#: preset name → :class:`PhantomSpec` (``spec.description`` says what it is).
PRESETS: dict[str, PhantomSpec] = _build_presets()


def get_preset(preset: str | PhantomSpec) -> PhantomSpec:
    from ..errors import InputError

    if isinstance(preset, PhantomSpec):
        return preset
    try:
        return PRESETS[str(preset)]
    except KeyError:
        raise InputError(f"phantom preset {preset!r}: unknown; expected one of {', '.join(PRESETS)}") from None
