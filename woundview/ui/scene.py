"""Where things are in the 3D view: the world's axes against the reference camera's, the live view's and a
result's camera framing, the light and the colours of what is drawn on the surface.  Numbers only (no viser)."""

from __future__ import annotations

import math

import numpy as np

# OpenCV camera frame (+X right, +Y down, +Z forward) → a z-up world for viser:
# world = (x, z, −y): the camera looks along +Y_world with +Z_world up.
R_WORLD_CAMERA = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
WXYZ_WORLD_CAMERA = (math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0)  # rotation of −90° about X

BOUNDARY_COLOR = (20, 200, 255)
LENGTH_COLOR = (250, 200, 30)
WIDTH_COLOR = (80, 220, 120)

#: where every camera looks in the live view (world axes; the camera looks along +Y): from just behind the
#: camera at the protocol's working distance, so the live cloud fills the view centred (it sat in the upper half)
LIVE_CAMERA = ((0.0, -0.08, 0.0), (0.0, 0.45, 0.0))
#: the 3D view's vertical field of view (viser's default), restored after looking through a keyframe
VIEW_FOV_RAD = math.radians(50.0)
#: where the one light shines from (towards the origin, the reference camera): behind the camera, a little above
LIGHT_POSITION = (0.0, -1.0, 0.3)
#: the wound's diameter as a fraction of the canvas's narrower side when a result is framed
FRAME_FILL = 0.5
