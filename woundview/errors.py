"""The project's own exceptions.

Anything a user, a file or a sensor can cause raises one of these (never an
``assert``), so the CLI and the UI can show one readable line instead of a
traceback.  A poor but valid result is *returned* with warnings on it instead.
"""

from __future__ import annotations


class WoundviewError(Exception):
    """Base class of every error woundview raises on purpose."""


class InputError(WoundviewError, ValueError):
    """A value or array that does not fit (shape, dtype, range)."""


class CaptureError(WoundviewError):
    """A capture folder or recording that cannot be read as asked."""


class DeviceError(WoundviewError):
    """The camera is missing, unplugged, too slow or on a bad link."""


class ReconstructionError(WoundviewError):
    """Registration or meshing could not produce a trustworthy surface."""


class SegmentationError(WoundviewError):
    """The segmentation model or its input is unusable."""


class MeasurementError(WoundviewError):
    """No measurement can be made (for instance no wound faces on the mesh)."""


class StoreError(WoundviewError):
    """The records store cannot be opened, is damaged, or was asked for something it does not hold."""
