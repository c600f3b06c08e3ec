"""The capture protocol's figures that more than one part of woundview states (one place, so they agree).

The working distance is said by the live capture hint, the app's Help page, the README and used by the
phantom's sweeps; tests hold each of them to :data:`WORKING_DISTANCE_M`.
"""

from __future__ import annotations

#: camera to wound, metres (the D435's depth noise is 0.85 mm at 45 cm; nearer than 40 cm the wound's
#: surroundings leave the view during a ±30° sweep, farther than 50 cm the noise grows with z²)
WORKING_DISTANCE_M: tuple[float, float] = (0.40, 0.50)


def working_distance_text() -> str:
    """ "40–50 cm", as Help, the README and the live hint write it."""
    lo, hi = WORKING_DISTANCE_M
    return f"{lo * 100:.0f}–{hi * 100:.0f} cm"
