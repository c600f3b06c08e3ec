"""``reanalyze``: every selected source version measured again on a Dask cluster, each result a new version.

Only this process (the client) touches the store; workers compute (:mod:`woundview.reanalysis.task`).  A result
is stored as it arrives, in one transaction of its own (files first, as every save), so a run stopped at any
moment — Ctrl-C, SIGKILL of this process or of a worker — loses nothing already stored, and the next run with the
same fingerprint skips what is stored and does the rest.  A new version never changes which version is current
unless ``make_current`` (audited), and never changes or removes another version.

The cluster: a ``LocalCluster`` of ``workers`` processes with one thread each (default: the machine's cores) or the
cluster at ``scheduler``.  A worker that dies while measuring has its job tried once more (:data:`RETRIES`; an
external scheduler also retries by its own ``allowed-failures`` before it reports the death, docs/records.md),
then the job is reported failed and the run goes on.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import exc as sa_exc

from ..errors import InputError, WoundviewError
from ..pipeline.options import INHERITED, MeasureOptions
from ..records.store import Actor, Store
from .fingerprint import Fingerprint, pipeline_fingerprint
from .jobs import KIND_MODEL, Job, Plan, Selection, plan_reanalysis
from .task import ERROR, read_job_files, run_job, warm_worker

log = logging.getLogger(__name__)

#: an unreachable scheduler is said within this (the issue: within 10 s)
CONNECT_TIMEOUT_S = 8.0
#: a scheduler that no worker joins within this is said so (instead of waiting for ever)
WORKERS_TIMEOUT_S = 60.0
#: a job whose worker died is tried again this many times (by this client: the local scheduler's own retries are
#: off, since it counts every job the dead worker held as a killer, and an innocent job could fail with a bad one)
RETRIES = 1
#: jobs in flight per worker.  One: a worker that dies takes with it every job it holds, and the scheduler counts
#: each as having killed a worker (measured: with two held per worker, a capture that killed its worker twice took
#: an innocent one down with it).  The next job is submitted as soon as a result arrives, before it is stored
IN_FLIGHT_PER_WORKER = 1
#: the environment the Nanny would set in each worker before it starts (distributed's default pins BLAS and
#: OpenMP to one thread and malloc's trim threshold): left as this process has them, so workers compute as
#: ``woundview measure`` does here
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MALLOC_TRIM_THRESHOLD_")

Event = dict[str, Any]
EventFn = Callable[[Event], None]


class ClusterError(WoundviewError):
    """The cluster cannot be reached or started."""


@dataclass
class Outcome:
    job: Job
    status: str  # stored | failed
    message: str = ""
    new_measurement_id: int | None = None
    new_version: int | None = None
    seconds: float | None = None
    worker: str | None = None
    phases: dict | None = None  # inside the worker: files_s (checks), measure_s (measure's own), pack_s


@dataclass
class RunReport:
    fingerprint: Fingerprint
    selection: str
    plan: Plan
    outcomes: list[Outcome] = field(default_factory=list)
    interrupted: bool = False
    dry_run: bool = False
    wall_s: float = 0.0
    cluster: str = ""

    @property
    def stored(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.status == "stored"]

    @property
    def failed(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.status == "failed"]


def _new_reason(job: Job, fp: Fingerprint) -> str:
    how = "" if job.kind == KIND_MODEL else f" with the {job.kind} of"
    of = f"version {job.version}" + (f" ({job.label})" if job.label != "automatic" else "")
    return f"re-analysed by {fp.label}{how or ' of'} {of}".replace("  ", " ")


SCHEMES = ("tcp", "tls")


def check_scheduler_address(address: str) -> tuple[str, str, int]:
    """(scheme, host, port) of ``tcp://HOST:PORT`` or ``tls://HOST:PORT``; InputError naming what is wrong."""
    from urllib.parse import urlsplit

    try:
        u = urlsplit(address)
        port = u.port
    except ValueError as exc:
        raise InputError(f"--scheduler {address!r}: {exc}; expected tcp://HOST:8786") from None
    if u.scheme not in SCHEMES or not u.hostname or port is None or u.path not in ("", "/"):
        raise InputError(
            f"--scheduler {address!r}: expected tcp://HOST:PORT or tls://HOST:PORT, such as tcp://10.0.0.5:8786"
        )
    return u.scheme, u.hostname, port


def probe_scheduler(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """ClusterError within ``timeout_s`` when nothing listens at the scheduler's address (checked before the
    store is opened and planned, which takes long on a large archive)."""
    import socket

    _scheme, host, port = check_scheduler_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ClusterError(
            f"scheduler {address}: not reachable within {timeout_s:.0f} s ({exc}); is `dask "
            f"scheduler` running there, and the port open?"
        ) from None


def _cluster(workers: int | None, scheduler: str | None):
    """(Client, closer, description)."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise ClusterError(f"Dask is not installed ({exc}): pip install 'dask[distributed]'") from None

    # distributed logs every connection at INFO on its own handler: ours stay the only lines unless -v
    logging.getLogger("distributed").setLevel(max(logging.WARNING, logging.getLogger().getEffectiveLevel()))

    if scheduler is not None:
        probe_scheduler(scheduler)
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(
                f"scheduler {scheduler}: not reachable within {CONNECT_TIMEOUT_S:.0f} s ({exc}); "
                f"is `dask scheduler` running there, and the port open?"
            ) from None
        except ValueError as exc:
            raise InputError(f"--scheduler {scheduler!r}: {exc}") from None
        try:
            client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
        except Exception:
            client.close()
            raise ClusterError(
                f"scheduler {scheduler}: no worker joined within {WORKERS_TIMEOUT_S:.0f} s; start "
                f"`dask worker {scheduler} --nthreads 1` on the machines that compute"
            ) from None
        return client, client.close, f"scheduler {scheduler}"
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise InputError(f"--workers {n}: expected at least 1")
    env = {k: os.environ[k] for k in THREAD_ENV if k in os.environ}
    with dask.config.set(
        {
            "distributed.scheduler.allowed-failures": 0,  # a death is ours to retry (see RETRIES)
            "distributed.scheduler.worker-saturation": 1.0,  # one job at a time per worker
            "distributed.nanny.pre-spawn-environ": env,
            "distributed.worker.daemon": False,
            "distributed.admin.tick.limit": "30s",
            # no HTTP server (dashboard, metrics) on the scheduler or the workers: nothing listens
            # but the loopback TCP ports the cluster itself needs
            "distributed.scheduler.http.routes": [],
            "distributed.worker.http.routes": [],
        }
    ):
        try:
            # security=True: mutual TLS with credentials made for this run, so that another user of the computer
            # cannot join the loopback cluster and run code as the store's owner
            cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                # the workers' own log: its errors come back to this process as the jobs' exceptions (reported
                # with the file they name); what is left is the cluster's plumbing, e.g. a heartbeat that missed
                # the scheduler on a loaded machine, logged with a traceback.  Shown with -v.
                silence_logs=logging.ERROR
                if logging.getLogger().getEffectiveLevel() <= logging.INFO
                else logging.CRITICAL,
                memory_limit=0,
                security=True,
            )
        except Exception as exc:
            raise ClusterError(f"could not start {n} local worker process(es): {exc}") from None
        client = Client(cluster, set_as_default=False)

    def close() -> None:
        try:
            client.close()
        finally:
            cluster.close()

    return client, close, f"{n} local worker process(es)"


class AlreadyStored(WoundviewError):
    def __init__(self, measurement_id: int) -> None:
        super().__init__(f"already re-analysed as measurement {measurement_id}")
        self.measurement_id = measurement_id


def _existing(store: Store, job: Job, fp: Fingerprint) -> int | None:
    """The re-analysis of ``job``'s source under ``fp`` already stored (by a run beside this one), or None."""
    from ..records import models as m
    from .jobs import reanalyses_under

    with store.engine.connect() as conn:
        rows = conn.execute(
            sa.select(m.measurements.c.id, m.measurements.c.parameters).where(m.measurements.c.visit_id == job.visit_id)
        ).all()
        conn.rollback()
    return reanalyses_under(rows, fp.id).get(job.measurement_id)


def _store_result(
    store: Store, job: Job, res: dict, fp: Fingerprint, *, make_current: bool, actor: Actor
) -> tuple[int, int]:
    # checked again just before the save: a second run started beside this one may have stored it (the window
    # left is the save itself; both would then be kept, each a whole version — never a changed one)
    done = _existing(store, job, fp)
    if done is not None:
        raise AlreadyStored(done)
    with tempfile.TemporaryDirectory(prefix="woundview-reanalysis-", dir=store.data_dir) as tmp:
        folder = Path(tmp)
        for name, data in res["files"].items():
            dest = (folder / name).resolve()
            if folder.resolve() not in dest.parents:
                raise WoundviewError(f"job {job.key}: the worker sent a file outside its folder ({name!r})")
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
        params = {
            "options": res.get("options") or job.options,
            "reanalysis": {
                "fingerprint": fp.id,
                "label": fp.label,
                "of_measurement_id": job.measurement_id,
                "of_version": job.version,
                "masks": job.kind,
                "worker": res.get("worker"),
                "seconds": res.get("seconds"),
                "phases": res.get("phases"),
                "pipeline": fp.to_json(),
            },
        }
        extra = {name: folder / name for name in res["files"] if name.startswith("keyframes/")}
        saved = store.save_measurement(
            job.wound_id,
            folder,
            visit_id=job.visit_id,
            capture_id=job.capture_id,
            extra_files=extra,
            parameters=params,
            reason=_new_reason(job, fp),
            make_current=make_current,
            algorithm_version=fp.label,
            actor=actor,
        )
    return saved.measurement_id, saved.version


def reanalyze(
    store: Store,
    selection: Selection,
    options: MeasureOptions | None = None,
    *,
    inherit: set[str] | frozenset[str] = frozenset(INHERITED),
    workers: int | None = None,
    scheduler: str | None = None,
    transfer: str = "shared",
    worker_data_dir: str | None = None,
    dry_run: bool = False,
    make_current: bool = False,
    progress: EventFn | None = None,
    actor: Actor | None = None,
    task: Callable = run_job,
) -> RunReport:
    """Re-analyse ``selection`` (see the module docstring); ``task`` is what workers run (tests inject faults)."""
    if transfer not in ("shared", "send"):
        raise InputError(f"--transfer {transfer!r}: expected shared or send")
    options = options or MeasureOptions()
    actor = actor or Actor("reanalyze", "system", "command line")
    t0 = time.perf_counter()
    if options.model:  # the same file for every worker, wherever it was started from
        options = options.with_(model=str(Path(options.model).resolve()))
    fp = pipeline_fingerprint(options, inherit)
    plan = plan_reanalysis(
        store,
        selection,
        options,
        fp.id,
        inherit=inherit,
        expect={
            "model_sha256": fp.parts["model_sha256"],
            "libraries": fp.parts["libraries"],
            "source_sha256": fp.parts["source_sha256"],
            "model_spec_sha256": fp.parts.get("model_spec_sha256"),
        },
    )
    report = RunReport(fp, selection.describe(), plan, dry_run=dry_run)
    emit = progress or (lambda e: None)
    emit(
        {
            "event": "plan",
            "todo": len(plan.todo),
            "done": len(plan.done),
            "not_sources": len(plan.not_sources),
            "captures": plan.selected_captures,
            "fingerprint": fp.label,
        }
    )
    if make_current and not dry_run:  # versions an earlier run stored under this fingerprint become current too
        for _src, new in plan.done:
            row = store.measurement(new)
            store.set_current_version(int(row["visit_id"]), int(row["version"]), actor=actor)  # audited if changed
    if dry_run or not plan.todo:
        report.wall_s = time.perf_counter() - t0
        return report
    client, close, report.cluster = _cluster(workers, scheduler)
    here = fp.parts["source_sha256"]
    try:
        try:  # imports in every worker now, not in its first capture; and each worker's woundview said up front
            for addr, ident in client.run(warm_worker).items():
                if ident.get("source_sha256") != here:
                    log.warning(
                        "worker %s runs another woundview (source %s, here %s): its captures will fail",
                        addr,
                        str(ident.get("source_sha256"))[:12],
                        here[:12],
                    )
        except Exception:
            log.debug("warming the workers", exc_info=True)
    except BaseException:  # Ctrl-C while the cluster starts: it is closed, not left running
        close()
        raise
    store.log_action(
        "reanalysis_started",
        actor=actor,
        fingerprint=fp.id,
        label=fp.label,
        selection=selection.describe(),
        jobs=len(plan.todo),
        cluster=report.cluster,
    )
    data_dir = worker_data_dir or str(Path(store.data_dir).resolve())  # a worker's working folder is its own
    pending = deque(plan.todo)
    tries: dict[str, int] = {}
    running: dict[Any, Job] = {}
    n_workers = max(1, len(client.scheduler_info().get("workers", {})) or (workers or 1))
    limit = IN_FLIGHT_PER_WORKER * n_workers
    try:
        from distributed import as_completed

        ac = as_completed([], loop=client.loop)

        def submit_more() -> None:
            while pending and len(running) < limit:
                job = pending.popleft()
                payload = None
                if transfer == "send":
                    try:
                        payload = read_job_files(job, str(store.data_dir))
                    except Exception as exc:
                        _finish(Outcome(job, "failed", str(exc)))
                        continue
                with warnings.catch_warnings():
                    # a sent sweep (~35 MB) travels inside its job: scattering it first would tie the job to the
                    # worker that holds it, busy or not
                    warnings.filterwarnings("ignore", message="Sending large graph")
                    fut = client.submit(
                        task,
                        job,
                        None if payload is not None else data_dir,
                        payload,
                        key=f"woundview-reanalyze-{fp.id}-{job.key}-{os.getpid()}-{time.time_ns()}",
                        pure=False,
                        retries=0,
                    )
                running[fut] = job
                ac.add(fut)

        def _finish(o: Outcome) -> None:
            report.outcomes.append(o)
            emit(
                {
                    "event": "job",
                    "status": o.status,
                    "key": o.job.key,
                    "capture_id": o.job.capture_id,
                    "message": o.message,
                    "new_version": o.new_version,
                    "stored": len(report.stored),
                    "failed": len(report.failed),
                    "skipped": len(plan.done),
                    "todo": len(plan.todo),
                    "elapsed_s": time.perf_counter() - t0,
                }
            )

        submit_more()
        for fut in ac:
            job = running.pop(fut)
            try:
                res = fut.result()
            except Exception as exc:
                name = type(exc).__name__
                if name == "KilledWorker" and tries.get(job.key, 0) < RETRIES:
                    tries[job.key] = tries.get(job.key, 0) + 1
                    log.warning("capture %s: the worker measuring it died; trying again", job.capture_id)
                    emit({"event": "retry", "key": job.key, "capture_id": job.capture_id})
                    pending.appendleft(job)
                    submit_more()
                    continue
                res = {
                    ERROR: (
                        f"capture {job.capture_id}: the worker measuring it died {RETRIES + 1} times "
                        f"(retried {RETRIES}x)"
                        if name == "KilledWorker"
                        else f"capture {job.capture_id}: {name}: {exc}"
                    )
                }
            finally:
                fut.release()
            submit_more()  # the freed worker gets its next job before this result is stored
            if ERROR in res:  # the worker's own checks (task.check_worker) included: another model, release
                _finish(Outcome(job, "failed", res[ERROR]))
            else:
                try:
                    mid, ver = _store_result(store, job, res, fp, make_current=make_current, actor=actor)
                except AlreadyStored as exc:  # another run stored it meanwhile: nothing to add
                    plan.done.append((job.measurement_id, exc.measurement_id))
                    emit({"event": "skipped", "key": job.key, "capture_id": job.capture_id})
                except (WoundviewError, OSError, sa_exc.SQLAlchemyError) as exc:
                    # a full disk, a locked or lost database: said for this capture, the run goes on
                    _finish(Outcome(job, "failed", f"capture {job.capture_id}: not stored ({exc})"))
                else:
                    _finish(
                        Outcome(job, "stored", "", mid, ver, res.get("seconds"), res.get("worker"), res.get("phases"))
                    )
    except KeyboardInterrupt:
        report.interrupted = True
        for fut in list(running):
            fut.cancel()
    finally:
        try:
            close()
        except Exception:
            log.debug("closing the cluster", exc_info=True)
    report.wall_s = time.perf_counter() - t0
    store.log_action(
        "reanalysis_finished",
        actor=actor,
        fingerprint=fp.id,
        stored=len(report.stored),
        failed=len(report.failed),
        skipped=len(plan.done),
        interrupted=report.interrupted,
    )
    return report
