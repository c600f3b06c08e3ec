"""The ArUco markers a sweep may carry beside the wound: their dictionary and OpenCV's detector for it.

Registration uses them to align keyframes (woundview.registration's marker path); segmentation keeps them out of
the wound mask (woundview.segmentation).  One place, so both read the same markers.
"""

from __future__ import annotations

from .errors import InputError

__all__ = ["MARKER_DICTIONARY", "aruco_detector"]

#: the markers woundview's phantoms carry and the marker registration expects (ids 0 and 1 of it)
MARKER_DICTIONARY = "DICT_4X4_50"


def aruco_detector(dictionary: str = MARKER_DICTIONARY):
    """An OpenCV ``ArucoDetector`` for ``dictionary`` (``DICT_4X4_50`` or ``4X4_50``), corners refined to subpixels."""
    import cv2

    name = dictionary if dictionary.startswith("DICT_") else f"DICT_{dictionary}"
    if not hasattr(cv2.aruco, name):
        raise InputError(
            f"marker dictionary {dictionary!r}: not an OpenCV ArUco dictionary (expected a name like DICT_4X4_50)"
        )
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)), params)
