"""woundview — non-contact measurement of chronic wounds from an RGB-D sweep."""

__version__ = "0.1.0"
