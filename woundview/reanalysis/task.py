"""What a worker does with one job: check the sweep's files, measure, hand the output back.  No store access.

The sweep reaches the worker one of two ways (``transfer``):

* ``"shared"`` — the worker reads the files from the data folder (the shared folder that several stations with
  PostgreSQL already mount, docs/records.md), at ``data_dir`` as the worker sees it;
* ``"send"`` — the client reads them and sends their bytes with the job (workers without the shared folder).

Either way each file is checked against the SHA-256 the store recorded before it is used: a missing or damaged
file fails that job with its name, never measures something else.  The output (the ``measure`` folder with the
keyframes' images) goes back as bytes: only the client writes to the store.
"""

from __future__ import annotations

import hashlib
import os
import socket
import tempfile
import time
from functools import lru_cache
from pathlib import Path
from typing import Any

from .jobs import Job

#: the worker's answer when something about the job (not the worker) is wrong
ERROR = "error"


class JobFailed(Exception):
    """A job that cannot be measured: a missing or damaged file, an unreadable capture."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@lru_cache(maxsize=1)
def worker_identity() -> dict[str, Any]:
    """The woundview and libraries this worker runs (compared with the job's: a fingerprint names one of each)."""
    from .. import __version__
    from .fingerprint import library_versions, source_sha256

    return {"woundview": __version__, "source_sha256": source_sha256(), "libraries": library_versions()}


@lru_cache(maxsize=8)
def _model_sha256(path: str) -> str:
    from ..records.files import sha256_file

    return sha256_file(Path(path))


def check_worker(job: Job) -> None:
    """JobFailed unless this worker computes what the job's fingerprint names: the same woundview source, the
    same libraries, the same model file (by SHA-256, where the job's options point)."""
    exp = job.expect or {}
    me = worker_identity()
    if exp.get("source_sha256") not in (None, me["source_sha256"]):
        raise JobFailed(
            f"capture {job.capture_id}: this worker runs another woundview (source "
            f"{me['source_sha256'][:12]}, the run's {exp['source_sha256'][:12]}): install the same "
            f"release on every worker"
        )
    libs = exp.get("libraries") or {}
    other = {k: (v, me["libraries"].get(k)) for k, v in libs.items() if me["libraries"].get(k) != v}
    if other:
        what = ", ".join(f"{k} {mine} (the run's {theirs})" for k, (theirs, mine) in sorted(other.items()))
        raise JobFailed(f"capture {job.capture_id}: this worker's libraries differ: {what}")
    if exp.get("model_sha256"):
        from ..pipeline.options import MeasureOptions
        from .fingerprint import model_file

        try:
            path = model_file(MeasureOptions.from_json(job.options))
        except Exception as exc:
            raise JobFailed(f"capture {job.capture_id}: {exc} on this worker") from None
        if _model_sha256(str(path)) != exp["model_sha256"]:
            raise JobFailed(
                f"capture {job.capture_id}: the model {path} on this worker differs from the run's "
                f"(SHA-256 {exp['model_sha256'][:12]})"
            )
        # the description holds the threshold and the edge σ calibration: a different one, different numbers
        spec = path.with_name(path.name + ".json")
        want = exp.get("model_spec_sha256")
        mine = _model_sha256(str(spec)) if spec.is_file() else None
        if "model_spec_sha256" in exp and mine != want:
            raise JobFailed(
                f"capture {job.capture_id}: the model description {spec} on this worker differs from "
                f"the run's (SHA-256 {(want or 'none')[:12]}, this worker's {(mine or 'none')[:12]})"
            )


def _job_paths(job: Job, data_dir: str) -> dict[str, Path]:
    from ..records.files import FILES_DIR

    root = (Path(data_dir) / FILES_DIR).resolve()
    out = {}
    for role, (rel, _digest) in sorted({**job.capture_files, **job.mask_files}.items()):
        p = (root / rel).resolve()
        if root not in p.parents:
            raise JobFailed(f"capture {job.capture_id}: file {rel!r} leaves the file store")
        out[role] = p
    return out


def _checked(job: Job, role: str, p: Path) -> bytes:
    digest = {**job.capture_files, **job.mask_files}[role][1]
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise JobFailed(f"{p}: missing (role {role} of capture {job.capture_id})") from None
    except OSError as exc:
        raise JobFailed(f"{p}: not readable ({exc})") from None
    if _sha256(data) != digest:
        raise JobFailed(f"{p}: damaged (SHA-256 differs from the record; capture {job.capture_id})")
    return data


def read_job_files(job: Job, data_dir: str) -> dict[str, bytes]:
    """role → bytes of the sweep's and masks' files (under ``data_dir/files``), each checked against the SHA-256
    the store recorded (what ``--transfer send`` sends)."""
    return {role: _checked(job, role, p) for role, p in _job_paths(job, data_dir).items()}


def link_job_files(job: Job, data_dir: str, dest: Path) -> None:
    """The checked files of ``job`` linked (not copied) under ``dest`` by role: the shared folder's own files are
    what is measured.  A file replaced between its check and its use would still be caught by nothing here: the
    store's files are written once and never replaced (records.files)."""
    for role, p in _job_paths(job, data_dir).items():
        _checked(job, role, p)
        link = _inside(dest, role)
        link.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(p, link)


def warm_worker() -> dict[str, Any]:
    """Import what a job needs (run once per worker when the cluster starts, so the first capture is not charged
    with the imports) → the worker's identity."""
    from .._scipy import install as quiet_scipy_docs

    quiet_scipy_docs()
    import woundview.pipeline.measure
    import woundview.segmentation
    import woundview.sources  # noqa: F401

    return worker_identity()


def _inside(root: Path, role: str) -> Path:
    dest = (root / role).resolve()
    if root.resolve() not in dest.parents:
        raise JobFailed(f"file role {role!r} leaves the job's folder")
    return root / role


def _write_roles(files: dict[str, bytes], root: Path) -> None:
    for role, data in files.items():
        dest = _inside(root, role)
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(data)


def run_job(job: Job, data_dir: str | None, payload: dict[str, bytes] | None = None) -> dict[str, Any]:
    """Measure ``job`` → {"key", "files": {name: bytes}, "seconds", "phases", "options", "worker"} or, when the job
    itself is at fault, {"key", "error": message} (a worker that dies is Dask's to retry, not ours).

    ``payload`` (``--transfer send``): the files' bytes, checked again here; else they are read from
    ``data_dir`` (the data folder as this worker sees it)."""
    t0 = time.perf_counter()
    try:
        check_worker(job)
        with tempfile.TemporaryDirectory(prefix="woundview-job-") as tmp:
            tmp = Path(tmp)
            if payload is not None:
                for role, data in payload.items():
                    rec = {**job.capture_files, **job.mask_files}.get(role)
                    if rec is None or _sha256(data) != rec[1]:
                        raise JobFailed(f"capture {job.capture_id}: sent file {role} does not match its record")
                _write_roles(payload, tmp)
            else:
                link_job_files(job, data_dir or "", tmp)
            phases = {"files_s": time.perf_counter() - t0}
            out = _measure(job, tmp, phases)
    except JobFailed as exc:
        return {"key": job.key, ERROR: str(exc)}
    except Exception as exc:
        from ..errors import WoundviewError

        what = str(exc) if isinstance(exc, (WoundviewError, OSError)) else f"{type(exc).__name__}: {exc}"
        return {"key": job.key, ERROR: f"capture {job.capture_id}: {what}"}
    options = phases.pop("options", job.options)
    return {
        "key": job.key,
        "files": out,
        "seconds": time.perf_counter() - t0,
        "phases": phases,
        "options": options,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def _measure(job: Job, tmp: Path, phases: dict[str, float]) -> dict[str, bytes]:
    """Measure the capture laid out under ``tmp`` (``capture/…``, ``masks/…``) → the output folder's files;
    ``phases`` gets the seconds of ``measure``'s own work (read, measure, write) and of what the job adds."""
    from .._scipy import install as quiet_scipy_docs
    from ..io import write_keyframe_images
    from ..pipeline.measure import run_measure
    from ..pipeline.options import MeasureOptions
    from ..sources import read_capture
    from ..sources.folder import load_masks_dir

    quiet_scipy_docs()  # as the command does (speed only)
    t0 = time.perf_counter()
    opts = MeasureOptions.from_json(job.options)
    cap = read_capture(str(tmp / "capture"), filters=opts.filters)
    masks = None
    if job.mask_files:
        masks = load_masks_dir(tmp / "masks", cap.frames)
        if len(masks) < len(cap.frames) and opts.frame_ids is None:
            ids = sorted(masks)
            if job.reference_frame in masks:
                ids = [job.reference_frame] + [i for i in ids if i != job.reference_frame]
            opts = opts.with_(frame_ids=tuple(ids))
    phases["options"] = opts.to_json()  # what was run (the frame ids a job's masks pinned included)
    result = run_measure(cap, opts.config(), masks=masks)
    out_dir = result.write(tmp / "out")
    t1 = time.perf_counter()
    kept = {v.index for v in result.views}
    write_keyframe_images([f for f in cap.frames if f.index in kept], cap.intrinsics, out_dir)
    out = {p.relative_to(out_dir).as_posix(): p.read_bytes() for p in sorted(out_dir.rglob("*")) if p.is_file()}
    phases.update(measure_s=t1 - t0, pack_s=time.perf_counter() - t1)
    return out
