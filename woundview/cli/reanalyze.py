"""``woundview reanalyze``: the stored captures measured again by this pipeline, each a new version.

Progress (done / failed / skipped, rate, time left) on stderr; the summary's table on stdout with the paths of
summary.json and summary.csv.  Exit codes: 0 every selected capture re-analysed (now or by an earlier run with
the same fingerprint), 1 one or more failed (each named, the others stored) or the store or cluster cannot be
reached, 2 bad usage, 130 interrupted (what was stored stays; run again to finish).
"""

from __future__ import annotations

import json
import sys
from datetime import datetime, timezone
from pathlib import Path

import click

from ..methods import ALL_MESHERS, REGISTRATION_METHODS
from ._common import RunFailed, cli_actor, open_cli_store, store_options, user_errors
from .measure import _check_head


def _actor():
    return cli_actor("reanalyze")


class _Progress:
    """One line per finished capture on stderr: what happened, the counts, the rate and the time left."""

    def __init__(self) -> None:
        self.todo = 0

    def __call__(self, e: dict) -> None:
        if e["event"] == "plan":
            self.todo = e["todo"]
            click.echo(
                f"reanalyze: {e['captures']} capture(s) selected; {e['todo']} version(s) to measure, "
                f"{e['done']} already re-analysed by this pipeline, {e['not_sources']} not re-analysable "
                f"— {e['fingerprint']}",
                err=True,
            )
            return
        if e["event"] == "skipped":
            click.echo(f"capture {e['capture_id']} ({e['key']}): already re-analysed by another run; skipped", err=True)
            return
        if e["event"] == "retry":
            click.echo(
                f"capture {e['capture_id']} ({e['key']}): the worker measuring it died; trying once more", err=True
            )
            return
        n = e["stored"] + e["failed"]
        rate = n / e["elapsed_s"] * 60 if e["elapsed_s"] > 0 else 0.0
        left = (self.todo - n) / rate if rate > 0 else float("nan")
        what = f"stored as version {e['new_version']}" if e["status"] == "stored" else f"FAILED: {e['message']}"
        eta = f"~{left:.1f} min left" if left == left else ""
        click.echo(
            f"[{n}/{self.todo}] capture {e['capture_id']} ({e['key']}): {what} · {e['stored']} done, "
            f"{e['failed']} failed, {e['skipped']} skipped · {rate:.1f}/min {eta}".rstrip(),
            err=True,
        )


@click.command("reanalyze")
@store_options
@click.option("--wound", "wound_id", type=int, default=None, help="Only this wound (its row id, as in wound:ID).")
@click.option("--patient", default=None, help="Only this patient's wounds (the identifier in the store).")
@click.option("--since", default=None, metavar="YYYY-MM-DD", help="Only visits on or after this date (UTC).")
@click.option("--all", "all_", is_flag=True, help="Every capture in the store.")
@click.option(
    "--model",
    type=click.Path(dir_okay=False),
    default=None,
    help="Segmentation model (ONNX); default: the shipped one.",
)
@click.option("--keyframes", type=int, default=None, help="Number of keyframes (default 4).")
@click.option(
    "--registration", type=click.Choice(REGISTRATION_METHODS), default=None, help="Default: each version's own."
)
@click.option(
    "--mesher",
    type=click.Choice(ALL_MESHERS),
    default=None,
    help="Default: each version's own.",
)
@click.option(
    "--head-direction",
    default=None,
    callback=lambda c, p, v: None if v is None else _check_head(c, p, v),
    help="Default: each version's own (keep it the same at every visit).",
)
@click.option(
    "--no-filters",
    is_flag=True,
    default=None,
    help="RealSense recordings: do not apply the depth filters (default: each version's own).",
)
@click.option("--workers", type=int, default=None, help="Local worker processes (default: the machine's cores).")
@click.option(
    "--scheduler", default=None, metavar="tcp://HOST:8786", help="An existing Dask cluster instead of local workers."
)
@click.option(
    "--transfer",
    type=click.Choice(["shared", "send"]),
    default="shared",
    show_default=True,
    help="shared: workers read the sweeps from the data folder (--worker-data); send: the files are "
    "sent with each job.",
)
@click.option(
    "--worker-data",
    default=None,
    metavar="DIR",
    help="The data folder as the workers see it (default: the same path as --data).",
)
@click.option(
    "--make-current",
    is_flag=True,
    help="Make each new version its visit's current one (audited). Default: the current version stays.",
)
@click.option("--dry-run", is_flag=True, help="Say what would be measured; measure and store nothing.")
@click.option(
    "--summary",
    "summary_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Folder for summary.json and summary.csv (default: DATA/reanalysis/<time>-<fingerprint>).",
)
@click.option("--json", "as_json", is_flag=True, help="Print summary.json on stdout instead of the table.")
def reanalyze(
    data_dir,
    database_url,
    wound_id,
    patient,
    since,
    all_,
    model,
    keyframes,
    registration,
    mesher,
    head_direction,
    no_filters,
    workers,
    scheduler,
    transfer,
    worker_data,
    make_current,
    dry_run,
    summary_dir,
    as_json,
):
    """Measure every selected capture again with this pipeline (and model) and store each result as a new version
    labelled with the pipeline's fingerprint; existing versions, and which one is current, stay as they are.

    Idempotent and resumable: what a run with the same fingerprint already stored is skipped.  A version made by
    an operator's correction is re-analysed with its edited masks.  Options not given are each version's own
    (head direction, registration, mesher, filters)."""
    chosen = [x for x in (wound_id is not None, patient is not None, since is not None, all_) if x]
    if len(chosen) != 1:
        raise click.UsageError("choose the captures with exactly one of --wound ID, --patient ID, --since DATE, --all")
    if workers is not None and scheduler is not None:
        raise click.UsageError("give --workers or --scheduler, not both")
    if workers is not None and workers < 1:
        raise click.UsageError("--workers must be at least 1")
    _run(
        data_dir,
        database_url,
        wound_id,
        patient,
        since,
        all_,
        model,
        keyframes,
        registration,
        mesher,
        head_direction,
        no_filters,
        workers,
        scheduler,
        transfer,
        worker_data,
        make_current,
        dry_run,
        summary_dir,
        as_json,
    )


@user_errors
def _run(
    data_dir,
    database_url,
    wound_id,
    patient,
    since,
    all_,
    model,
    keyframes,
    registration,
    mesher,
    head_direction,
    no_filters,
    workers,
    scheduler,
    transfer,
    worker_data,
    make_current,
    dry_run,
    summary_dir,
    as_json,
):
    from ..pipeline.options import INHERITED, MeasureOptions
    from ..reanalysis import Selection, parse_since, write_run_summary
    from ..reanalysis import reanalyze as run

    given = {
        "registration": registration,
        "mesher": mesher,
        "head_direction": head_direction,
        "filters": None if not no_filters else False,
    }
    base = MeasureOptions(keyframes=keyframes, model=model, **{k: v for k, v in given.items() if v is not None})
    base.config()
    inherit = {k for k in INHERITED if given[k] is None}
    sel = Selection(wound_id=wound_id, patient=patient, since=parse_since(since), all=all_)
    if scheduler is not None and not dry_run:  # said within seconds, before a large store is opened and planned
        from ..reanalysis.run import probe_scheduler

        probe_scheduler(scheduler)
    with open_cli_store(data_dir, database_url, actor=_actor(), create=False) as st:
        report = run(
            st,
            sel,
            base,
            inherit=inherit,
            workers=workers,
            scheduler=scheduler,
            transfer=transfer,
            worker_data_dir=worker_data,
            dry_run=dry_run,
            make_current=make_current,
            progress=_Progress(),
            actor=_actor(),
        )
        if dry_run:
            for job in report.plan.todo:
                click.echo(
                    f"would measure: capture {job.capture_id}, visit {job.visit_id}, version {job.version} "
                    f"({job.label}; {job.kind})"
                )
            for mid, why in report.plan.not_sources:
                click.echo(f"not re-analysable: measurement {mid}: {why}")
            click.echo(
                f"{len(report.plan.todo)} to measure, {len(report.plan.done)} already re-analysed by "
                f"{report.fingerprint.label}"
            )
            return
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        out = summary_dir or Path(st.data_dir) / "reanalysis" / f"{stamp}-{report.fingerprint.id}"
        doc, paths = write_run_summary(st, report, out)
    if as_json:
        click.echo(json.dumps(doc, indent=2, default=str))
    else:
        _table(doc)
        click.echo(f"summary: {paths[0]}")
        click.echo(f"table:   {paths[1]}")
    for o in report.failed:
        click.echo(
            f"failed: capture {o.job.capture_id} (visit {o.job.visit_id}, version {o.job.version}): {o.message}",
            err=True,
        )
    if report.interrupted:
        click.echo(f"interrupted: {len(report.stored)} stored this run; run the same command again to finish", err=True)
        sys.exit(130)
    if report.failed:
        click.echo(f"{len(report.failed)} of {len(report.plan.todo)} failed; the others are stored", err=True)
        raise RunFailed()


def _table(doc: dict) -> None:
    click.echo(
        f"{doc['fingerprint']['label']}: {doc['stored']} stored, {doc['skipped']} skipped (already "
        f"done), {doc['failed']} failed, {doc['pairs']} old/new pairs compared"
    )
    click.echo(f"{'number':15s} {'status changed':>15s} {'median Δ %':>11s} {'p95 |Δ| %':>10s} {'max |Δ| %':>10s}")

    def f(x):
        return f"{'—':>10s}" if x is None else f"{100 * x:10.2f}"

    for k, s in doc["numbers"].items():
        d = s["relative_change"]
        p95 = d.get("p95_abs")
        mx = d.get("max_abs")
        click.echo(f"{k:15s} {s['status_changed']:15d} {f(d.get('median')):>11s} {f(p95)} {f(mx)}")
    moved = doc["area_moved_beyond_sdc"]
    click.echo(f"areas moved by more than their smallest detectable change: {len(moved)}")
    for r in moved[:20]:
        click.echo(
            f"  capture {r['capture_id']} (visit {r['visit_id']}): {r['area_old_mm2']:.1f} → "
            f"{r['area_new_mm2']:.1f} mm² (SDC {r['area_sdc_mm2']:.1f})"
        )
