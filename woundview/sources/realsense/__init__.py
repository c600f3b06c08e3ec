"""Intel RealSense frame sources: recordings (``.db3`` / legacy ``.bag``) and a live D4xx camera.

Every frame is delivered as an :class:`~woundview.types.RGBDFrame`: colour RGB
uint8, depth float32 metres (z16 × the depth scale read from the sensor, 0 =
no reading) aligned to the colour camera, after the RealSense post-processing
filters (disparity → spatial → temporal → disparity⁻¹ → hole filling) unless
``filters=False``.

What touches pyrealsense2 is kept in a few small functions so that the
pipeline substitute of :mod:`woundview.sources._fake_rs` stays honest: the live
source talks to a pipeline and a config made by an injected factory; the
frames it gets back are real ``rs.frameset`` objects (the substitute makes them
with ``rs.software_device``), so alignment and filtering are librealsense's own.

Facts this package relies on (pyrealsense2 2.59, ``shared/docs/libraries.md``
and measured here):

* 2.59 records ROS2 ``.db3`` only; legacy ``.bag`` still plays back.
* Starting playback through ``rs.pipeline`` and calling ``set_real_time(False)``
  afterwards lost 1–5 of the first frames in 6 of 12 runs of a 60-frame file.
  Loading the file with ``rs.context().load_device``, pausing it, switching
  real time off, starting both sensors into an ``rs.syncer`` and only then
  resuming lost none in several hundred playbacks (see ``RecordingSource._frames``).
* The syncer hands out the very first depth and colour frames as two
  one-frame sets (it has not seen both streams yet); :class:`.frames._Pairer` pairs
  them by timestamp so frame 0 is kept.
* ``rs.align`` between two streams with *identical* intrinsics and identity
  extrinsics punches holes in 5 % of the pixels (rounding of the projected
  pixel footprints).  Such depth is already aligned, so alignment is skipped

The package, by seam: :mod:`.common` (pyrealsense2, the D435's settings, helpers the others share),
:mod:`.recorder` (:func:`write_recording`), :mod:`.frames` (frames → RGBDFrame: filters, alignment, pairing),
:mod:`.playback` (:class:`RecordingSource`) and :mod:`.live` (:class:`LiveRealSenseSource`).  This module
only re-exports their public names.
"""

from .common import D435_FPS, D435_HEIGHT, D435_WIDTH
from .live import LiveRealSenseSource, StreamInterrupted
from .playback import RecordingSource
from .recorder import write_recording

__all__ = [
    "write_recording",
    "RecordingSource",
    "LiveRealSenseSource",
    "StreamInterrupted",
    "D435_WIDTH",
    "D435_HEIGHT",
    "D435_FPS",
]
