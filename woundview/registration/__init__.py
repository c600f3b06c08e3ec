"""Registration of keyframes to the reference keyframe: RGB-D odometry and ArUco markers.

Both methods return one :class:`KeyframeResult` per keyframe, the reference
first (identity).  A keyframe that did not converge, whose tracking jumped or
that shares too few marker corners with the reference is *kept in the list*
with ``kept=False`` and a ``reason``, and a warning is logged: it is never
silently used.

RGB-D odometry (Park et al. 2017, Open3D's tensor implementation).  Aligning
keyframes from the identity fails on a hand-held arc (evenly spaced views are up
to 60° apart), so we track through consecutive frames at reduced resolution,
with a stride when frames are many, using the previous step as the motion
prediction.  Tracking is millimetres off (up to 20 mm over a 73° arc on the
phantoms), so the keyframes are then placed by a pose graph of keyframe pairs
refined at full resolution (:func:`register_odometry` lists the steps): one
refinement of a keyframe against the reference alone either jumps to a wrong
minimum at 46–48° (the issue's leg phantom: kept 2.6° wrong) or is dropped
although right (a 73° pair here "jumped" 21 mm from a tracked pose that was
21 mm off); with every pair checked against the others a wrong one is voted out
and a keyframe no accepted pair links to the reference is dropped.  Measured on
2 shared cores (``shared/docs/libraries.md``): tensor hybrid odometry ≈ 47 ms
(default iterations) to ≈ 140 ms ((30, 20, 10)) a 640×480 pair, the legacy one
≈ 300 ms; (10, 5, 3) iterations diverge on some 5–9° steps, (30, 20, 10)
converge on all.

ArUco markers: corners detected with sub-pixel refinement, lifted to 3D by
intersecting each corner's ray with a robust quadratic surface fitted to the
depth around the marker (depth at a single corner is unreliable; a plane over
the marker alone tilts by degrees under D435-like noise: on the pis4 phantom
the median bed displacement was 0.64 mm with the marker's own pixels, 0.31 mm
with its quad scaled 1.6×, 0.16 mm scaled 3×, all 27 two-marker frames ≤ 0.3 mm),
then the rigid transform minimising the point-to-point error over the shared
corners (Kabsch/Umeyama without scale).

The package, by seam: :mod:`.results` (what registration returns), :mod:`.options` (both methods'
parameters), :mod:`.geometry` (Kabsch and rigid-transform helpers), :mod:`.tracking` (Open3D's odometry as a
pair solver, frame-to-frame tracking), :mod:`.graph` (the pose graph: consensus, pruning, least squares),
:mod:`.odometry` (:func:`register_odometry`), :mod:`.marker_poses` (:func:`register_markers`) and
:mod:`.dispatch` (:func:`register`).  This module only re-exports their public names.
"""

from ..methods import REGISTRATION_METHODS
from .dispatch import register
from .geometry import kabsch, rotation_angle_rad
from .graph import GraphEdge as GraphEdge  # re-exported, not in __all__ (as before the split)
from .marker_poses import MarkerObservation, detect_markers, register_markers
from .odometry import register_odometry
from .options import MarkerOptions, OdometryOptions
from .results import KeyframeResult, RegistrationResult

__all__ = [
    "KeyframeResult",
    "RegistrationResult",
    "OdometryOptions",
    "MarkerOptions",
    "REGISTRATION_METHODS",
    "register",
    "register_odometry",
    "register_markers",
    "kabsch",
    "rotation_angle_rad",
    "detect_markers",
    "MarkerObservation",
]
