"""Reading a ``woundview measure`` output folder: the measurements and the files to keep with them."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import CaptureError, InputError
from ..types import Measurements
from .files import sha256_file

#: file name in the folder → role in the store (masks/ and images are added by pattern)
KNOWN_FILES = {
    "measurements.json": "measurements",
    "mesh.ply": "mesh",
    "wound_bed.ply": "wound_bed",
    "poses.txt": "poses",
    "reconstruction.json": "reconstruction",
    "boundary.json": "boundary",
}
IMAGE_NAMES = (
    "image.png",
    "image.jpg",
    "wound.png",
    "wound.jpg",
    "color.png",
    "color.jpg",
    "reference.png",
    "reference.jpg",
)


@dataclass
class MeasureFolder:
    path: Path
    measurements: dict[str, Any]
    files: dict[str, Path] = field(default_factory=dict)  # role → path

    @property
    def quality_status(self) -> str:
        return self.measurements["quality"]["status"]

    def manifest_sha256(self) -> str:
        """SHA-256 over the sorted (role, file SHA-256) pairs: the capture's hash."""
        return manifest_sha256({role: sha256_file(p) for role, p in self.files.items()})


def manifest_sha256(role_hashes: dict[str, str]) -> str:
    lines = "".join(f"{role}\t{digest}\n" for role, digest in sorted(role_hashes.items()))
    return hashlib.sha256(lines.encode()).hexdigest()


def validate_measurements(doc: Any, where: str) -> dict[str, Any]:
    """Check a ``measurements.json`` document against its model (:meth:`Measurements.from_dict
    <woundview.types.Measurements.from_dict>`); raise :class:`CaptureError` naming ``where`` and the field.
    The document is returned as it came (a file without ``by_measure`` keeps having none)."""
    try:
        Measurements.from_dict(doc, where)
    except InputError as exc:
        raise CaptureError(str(exc)) from None
    return doc


def read_measure_folder(path: str | Path) -> MeasureFolder:
    p = Path(path)
    mj = p / "measurements.json"
    if not p.is_dir():
        raise CaptureError(f"{p}: not a folder (expected a `woundview measure` output folder)")
    if not mj.is_file():
        raise CaptureError(f"{p}: no measurements.json (expected a `woundview measure` output folder)")
    try:
        doc = json.loads(mj.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(f"{mj}: not readable JSON ({exc})") from exc
    validate_measurements(doc, str(mj))
    files: dict[str, Path] = {}
    for name, role in KNOWN_FILES.items():
        if (p / name).is_file():
            files[role] = p / name
    for name in IMAGE_NAMES:
        if (p / name).is_file():
            files["image"] = p / name
            break
    masks = p / "masks"
    if masks.is_dir():
        for m in sorted(masks.iterdir()):
            if m.is_file() and not m.name.endswith(".tmp"):
                files[f"masks/{m.name}"] = m
    return MeasureFolder(p, doc, files)
