"""Shared fixtures.

Phantom captures are rendered once per test session and shared (rendering is
the slow part of most tests); real data from ``../shared/data`` is read in
place and tests that need it skip with a clear reason when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# the throwaway PostgreSQL server and the two-backend `backend` fixture, for every test module that asks
pytest_plugins = ["_pg"]

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("WOUNDVIEW_SHARED_DATA", ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data folder {SHARED_DATA} is absent (set WOUNDVIEW_SHARED_DATA)")
    return SHARED_DATA


def _shared(name: str) -> Path:
    p = SHARED_DATA / name
    if not p.is_dir():
        pytest.skip(f"shared data {p} is absent")
    return p


@pytest.fixture(scope="session")
def open3d_rgbd() -> Path:
    return _shared("open3d-rgbd")


@pytest.fixture(scope="session")
def livingroom60() -> Path:
    return _shared("livingroom-60")


@pytest.fixture(scope="session")
def fuseg_train() -> Path:
    return _shared("fuseg-train")


@pytest.fixture(scope="session")
def phantom_factory(tmp_path_factory):
    """``phantom_factory(preset, **options) -> Path`` of a written phantom capture, cached per session.

    Options are those of :func:`woundview.phantom.write_phantom` (frames, seed, skin, markers, format).
    """
    from woundview.phantom import write_phantom

    cache: dict[tuple, Path] = {}

    def make(preset: str = "pis4", **options) -> Path:
        key = (preset, tuple(sorted(options.items())))
        if key not in cache:
            out = tmp_path_factory.mktemp(f"phantom-{preset}")
            cache[key] = write_phantom(out, preset=preset, **options)
        return cache[key]

    return make


@pytest.fixture(scope="session")
def phantom_pis4(phantom_factory) -> Path:
    """The default 40-frame pis4 phantom with markers, as a capture folder (gt/ inside)."""
    return phantom_factory("pis4", frames=40, seed=0)


@pytest.fixture(scope="session")
def phantom_pis4_loaded(phantom_pis4):
    """The default pis4 phantom read back: {"capture", "gt", "masks"} (shared by reconstruction tests)."""
    from woundview.phantom import read_ground_truth
    from woundview.sources import read_capture
    from woundview.sources.folder import load_masks_dir

    cap = read_capture(phantom_pis4)
    return {
        "path": phantom_pis4,
        "capture": cap,
        "gt": read_ground_truth(phantom_pis4),
        "masks": load_masks_dir(phantom_pis4 / "gt" / "masks", cap.frames),
    }
