"""The pipeline's fingerprint: what a re-analysed version is labelled with, and how a second run knows it is done.

Two runs share a fingerprint exactly when they would compute the same numbers from the same capture: the same
woundview source (its version, the git commit where the package sits in a checkout, and — because a checkout may
hold uncommitted changes, and an installed wheel has no commit — a SHA-256 of the package's own source files), the
same options and configurations (every field of the :class:`~woundview.pipeline.measure.MeasureConfig` the options
make, defaults included), the same segmentation model file (its SHA-256), and the same versions of the libraries
that compute (numpy, scipy, Open3D, trimesh, onnxruntime).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import subprocess
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import InputError
from ..pipeline.options import MeasureOptions
from ..records.files import sha256_file

log = logging.getLogger(__name__)

PACKAGE_DIR = Path(__file__).resolve().parents[1]
LIBRARIES = ("numpy", "scipy", "open3d", "trimesh", "onnxruntime", "opencv-python-headless")


@dataclass(frozen=True)
class Fingerprint:
    id: str  # 16 hex digits of the SHA-256 of ``parts``
    label: str  # "woundview 0.1.0 (git 2c7a735) fp 1a2b…": the stored versions' algorithm_version
    parts: dict[str, Any]  # what was hashed

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "label": self.label, **self.parts}


def source_sha256(package_dir: Path = PACKAGE_DIR) -> str:
    """SHA-256 over the package's Python files (relative path and content, sorted): its code, whatever git says."""
    h = hashlib.sha256()
    for p in sorted(package_dir.rglob("*.py")):
        if "__pycache__" in p.parts:
            continue
        h.update(p.relative_to(package_dir).as_posix().encode() + b"\0")
        h.update(p.read_bytes() + b"\0")
    return h.hexdigest()


def git_commit(package_dir: Path = PACKAGE_DIR) -> str | None:
    """The commit of the checkout the package is imported from, or None (an installed wheel, no git)."""
    if not (package_dir.parent / ".git").exists():
        return None
    try:
        out = subprocess.run(
            ["git", "-C", str(package_dir.parent), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and len(commit) == 40 else None


def model_file(options: MeasureOptions) -> Path:
    from ..segmentation import default_model_path

    p = Path(options.model) if options.model else default_model_path()
    if not p.is_file():
        raise InputError(f"--model {p}: no such model file")
    return p


def _plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return repr(obj)


def library_versions() -> dict[str, str | None]:
    out = {}
    for pkg in LIBRARIES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    try:  # whichever OpenCV wheel provides cv2
        import cv2

        out["cv2"] = cv2.__version__
    except ImportError:
        out["cv2"] = None
    return out


def pipeline_fingerprint(options: MeasureOptions, inherit: set[str] | frozenset[str] | None = None) -> Fingerprint:
    """The fingerprint of re-analysing with ``options`` here, each version taking ``inherit`` (default: all of
    :data:`~woundview.pipeline.options.INHERITED`) from the version it re-runs: what it inherits is a function of
    that version, but *which* options it inherits is the command's (``--registration odometry`` is not the same
    run as none)."""
    from ..pipeline.options import INHERITED

    inherit = set(INHERITED if inherit is None else inherit)
    model = model_file(options)
    options = options.with_(keyframes=options.keyframes or 4)  # None means 4: one computation, one name
    cfg = _plain(options.with_(model=None).config())
    libs = library_versions()
    commit = git_commit()
    parts = {
        "woundview": __version__,
        "git_commit": commit,
        "source_sha256": source_sha256(),
        "options": options.with_(model=None).to_json(),
        "inherited": sorted(inherit),
        "config": cfg,
        "model_sha256": sha256_file(model),
        "model_file": model.name,
        "libraries": libs,
    }
    sidecar = model.with_name(model.name + ".json")  # the model's thresholds and preprocessing
    parts["model_spec_sha256"] = sha256_file(sidecar) if sidecar.is_file() else None
    digest = hashlib.sha256(json.dumps(parts, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    fid = digest[:16]
    where = f"git {commit[:7]}" if commit else f"src {parts['source_sha256'][:7]}"
    label = f"woundview {__version__} ({where}) fp {fid}"
    return Fingerprint(fid, label, parts)
