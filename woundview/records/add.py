"""``woundview store add``: a capture measured (or a ``measure`` output) stored as the app's save stores it.

One visit, one capture, one measurement version: the measure output folder with the keyframes' colour images
(``keyframes/``, so the app shows a reopened result as it shows a saved one), and the sweep itself as the capture's
files (role ``capture/…``): a capture folder's files as they are, a recording written as a capture folder (the
frames after the recording's depth filters, as the app writes them).  The options the capture was measured with are
kept with the version (``parameters.options``), so that ``woundview reanalyze`` can run it again the same way.
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass
from datetime import date, datetime, timezone
from pathlib import Path

from ..errors import CaptureError, InputError
from ..pipeline.options import MeasureOptions
from ..progress import ProgressFn
from .files import sha256_file
from .identifiers import check_identifier
from .importer import UNKNOWN_SITE
from .measure_folder import manifest_sha256, read_measure_folder
from .store import Actor, Saved, Store, StoreError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Added:
    """What ``add_capture`` did: the rows it made (``saved`` None when the capture was already stored)."""

    patient_id: int
    wound_id: int
    saved: Saved | None
    status: str  # the version's overall quality status
    created: tuple[str, ...] = ()  # "patient", "wound": what was new
    already_visit: int | None = None


def parse_visit_date(value: str | None) -> datetime | None:
    """``YYYY-MM-DD`` → noon UTC of that day (a date, not a time: noon keeps it the same day in every zone)."""
    if value is None:
        return None
    try:
        d = date.fromisoformat(value)
    except ValueError:
        raise InputError(f"--visit-date {value!r}: expected YYYY-MM-DD") from None
    return datetime(d.year, d.month, d.day, 12, tzinfo=timezone.utc)


def capture_files_of(capture: Path) -> dict[str, Path]:
    """role ``capture/<relative path>`` → file, of a capture folder (``*.tmp`` left out)."""
    out = {
        f"capture/{p.relative_to(capture).as_posix()}": p
        for p in sorted(capture.rglob("*"))
        if p.is_file() and not p.name.endswith(".tmp")
    }
    if not out:
        raise CaptureError(f"{capture}: the capture folder holds no files")
    return out


def _find(store: Store, patient: str, wound: str, *, existing_only: bool) -> tuple[int | None, int | None]:
    """(patient id, wound id) where the store holds them (None where not); with ``existing_only`` a missing one
    is an error naming it."""
    check_identifier("patient", patient)
    if not wound or not wound.strip():
        raise InputError("--wound: expected the wound's label, such as W1")
    pid = store.find_patient(patient)
    if pid is None and existing_only:
        raise StoreError(
            f"patient {patient!r}: not in the store (--existing-only); add it without "
            f"--existing-only or check the identifier"
        )
    wid = None if pid is None else next((w["id"] for w in store.wounds_of(pid) if w["label"] == wound.strip()), None)
    if pid is not None and wid is None and existing_only:
        labels = ", ".join(w["label"] for w in store.wounds_of(pid)) or "none"
        raise StoreError(
            f"wound {wound!r} of patient {patient!r}: not in the store (--existing-only; its wounds: {labels})"
        )
    return pid, wid


def _create(
    store: Store, pid: int | None, wid: int | None, patient: str, wound: str, body_site: str | None, actor: Actor
) -> tuple[int, int, tuple[str, ...]]:
    created = []
    if pid is None:
        pid = store.create_patient(pseudonym=patient, actor=actor)
        created.append("patient")
    if wid is None:
        wid = store.add_wound(pid, body_site or UNKNOWN_SITE, label=wound.strip(), actor=actor)
        created.append("wound")
    return int(pid), int(wid), tuple(created)


def add_capture(
    store: Store,
    capture: str | Path,
    *,
    patient: str,
    wound: str,
    options: MeasureOptions | None = None,
    masks_dir: str | Path | None = None,
    from_measure: str | Path | None = None,
    visited_at: datetime | None = None,
    body_site: str | None = None,
    existing_only: bool = False,
    actor: Actor | None = None,
    progress: ProgressFn | None = None,
) -> Added:
    """Measure ``capture`` (or take ``from_measure``, a ``measure`` output of it) and store it for ``wound`` of
    ``patient`` (both created, audited, unless ``existing_only``).  A capture whose files are already stored for
    that wound is not stored again (``Added.saved`` None, ``already_visit`` its visit)."""
    from ..io import write_keyframe_images
    from ..pipeline.measure import run_measure
    from ..sources import read_capture
    from ..sources.folder import load_masks_dir, write_capture_folder

    actor = actor or Actor("cli", "system", "command line")
    options = options or MeasureOptions()
    cfg = options.config()  # bad options refused before anything is read or stored
    capture = Path(capture)
    if not capture.exists():
        raise CaptureError(f"{capture}: no such capture folder or recording")
    if from_measure is not None:
        folder = read_measure_folder(Path(from_measure))  # readable before anything is stored
        if folder.measurements.get("schema") is None:
            raise CaptureError(f"{from_measure}: not a measure output")
    # nothing is created before the capture has been read and measured: a bad capture leaves no new patient
    pid, wid = _find(store, patient, wound, existing_only=existing_only)
    with tempfile.TemporaryDirectory(prefix="woundview-add-", dir=store.data_dir) as tmp:
        tmp = Path(tmp)
        cap = None
        if capture.is_dir():
            shared = capture_files_of(capture)
        if from_measure is None or not capture.is_dir():
            cap = read_capture(str(capture), filters=options.filters, progress=progress)
        if not capture.is_dir():  # a recording: its frames as the app writes them
            write_capture_folder(cap, tmp / "capture", masks=False)
            shared = capture_files_of(tmp / "capture")
        manifest = manifest_sha256({r: sha256_file(p) for r, p in shared.items()})
        already = None if wid is None else store.visit_with_capture_files(wid, manifest)
        if already is not None:
            log.info("capture %s already stored for wound %s (visit %s)", capture, wid, already)
            return Added(int(pid), int(wid), None, "", (), already_visit=already)
        if from_measure is None:
            masks = load_masks_dir(Path(masks_dir), cap.frames) if masks_dir is not None else None
            result = run_measure(cap, cfg, masks=masks, progress=progress)
            measured = result.write(tmp / "measured")
            kept = {v.index for v in result.views}
            extra = write_keyframe_images([f for f in cap.frames if f.index in kept], cap.intrinsics, measured)
            reason, params = "measured", {"options": options.to_json(), "masks": "given" if masks else None}
        else:
            measured, extra = Path(from_measure), {}
            reason, params = "measured", {"options": None, "from_measure": True}
        pid, wid, created = _create(store, pid, wid, patient, wound, body_site, actor)
        saved = store.save_measurement(
            wid,
            measured,
            visited_at=visited_at,
            source={"kind": "woundview store add", "source": capture.name},
            extra_files={**shared, **extra},
            parameters=params,
            reason=reason,
            actor=actor,
        )
    doc = store.measurement(saved.measurement_id)
    return Added(pid, wid, saved, str(doc["quality_status"]), created)
