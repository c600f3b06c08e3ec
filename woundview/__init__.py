"""woundview — non-contact measurement of chronic wounds from an RGB-D sweep."""

__version__ = "0.1.0"

# before any frame or Open3D buffer is allocated: the same input must give the same bits (see determinism.py)
from .determinism import pin_allocation as _pin_allocation  # noqa: E402

_pin_allocation()

# SciPy's import without its docstring formatting (≈ 0.25 s CPU of every measure; see _scipy.py)
from ._scipy import install as _quiet_scipy_docs  # noqa: E402

_quiet_scipy_docs()
