"""The names of the interchangeable methods of each stage, in one light module (no NumPy, no Open3D).

The command line builds its choices from these at start-up; the stages (:mod:`woundview.registration`,
:mod:`woundview.meshing`) re-export them and dispatch on them.
"""

from __future__ import annotations

#: how keyframes are aligned: RGB-D odometry, or the ArUco markers beside the wound
REGISTRATION_METHODS = ("odometry", "markers")
#: the default install's meshers (benchmarked by default)
MESHERS = ("bspline", "poisson", "ball-pivoting", "alpha-shape")
#: meshers that need the optional extra: pip install -e ".[neural]"
NEURAL_MESHERS = ("digs",)
ALL_MESHERS = MESHERS + NEURAL_MESHERS
