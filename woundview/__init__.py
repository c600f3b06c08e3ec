"""woundview — non-contact measurement of chronic wounds from an RGB-D sweep."""

__version__ = "0.2.0"

# before any frame or Open3D buffer is allocated: the same input must give the same bits (see determinism.py)
from .determinism import pin_allocation as _pin_allocation

_pin_allocation()
