"""``woundview store add CAPTURE --patient ID --wound ID``: a capture measured and stored from the command line.

Exit codes as every command: 0 stored (or already stored), 1 failed (the store cannot be opened, an unknown
patient or wound with --existing-only, a bad capture; the measurement itself rejected: stored, with its status,
exit 1 as ``measure``), 2 bad usage.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from ._common import Progress, RunFailed, capture_argument, cli_actor, open_cli_store, store_options, user_errors
from .measure import measure_options


def _actor():
    return cli_actor("store")


@click.group("store")
def store() -> None:
    """The records store from the command line (the app's Session tab does the same)."""


@store.command("add")
@capture_argument
@click.option("--patient", required=True, help="The patient's identifier (pseudonym) in the store.")
@click.option("--wound", required=True, help="The wound's label for that patient (W1, W2 …).")
@click.option("--visit-date", default=None, metavar="YYYY-MM-DD", help="The visit's date (default: now).")
@click.option("--body-site", default=None, help="Body site of a wound that is new to the store.")
@click.option(
    "--existing-only",
    is_flag=True,
    help="Refuse (exit 1) instead of creating a patient or wound the store does not hold.",
)
@click.option(
    "--from-measure",
    "from_measure",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Store this `woundview measure` output of CAPTURE instead of measuring again.",
)
@measure_options
@store_options
def add(
    capture,
    patient,
    wound,
    visit_date,
    body_site,
    existing_only,
    from_measure,
    no_filters,
    masks_dir,
    options,
    data_dir,
    database_url,
):
    """Measure CAPTURE (a capture folder or a .db3/.bag recording) and store the sweep, the result and an audit
    entry, as the app's save does: one visit of wound WOUND of patient PATIENT (both created, audited, unless
    --existing-only).  A sweep already stored for that wound is not stored again."""
    if from_measure is not None and masks_dir is not None:
        raise click.UsageError("--masks measures again: not with --from-measure")
    _add(
        capture,
        patient,
        wound,
        visit_date,
        body_site,
        existing_only,
        from_measure,
        no_filters,
        masks_dir,
        options,
        data_dir,
        database_url,
    )


@user_errors
def _add(
    capture,
    patient,
    wound,
    visit_date,
    body_site,
    existing_only,
    from_measure,
    no_filters,
    masks_dir,
    options,
    data_dir,
    database_url,
):
    from ..records.add import add_capture, parse_visit_date

    options = dataclasses.replace(options, filters=not no_filters)
    options.config()  # bad options: before the store is opened
    visited_at = parse_visit_date(visit_date)
    with open_cli_store(data_dir, database_url, actor=_actor(), create=not existing_only) as st:
        with Progress("store add") as progress:
            added = add_capture(
                st,
                capture,
                patient=patient,
                wound=wound,
                options=options,
                masks_dir=masks_dir,
                from_measure=from_measure,
                visited_at=visited_at,
                body_site=body_site,
                existing_only=existing_only,
                actor=_actor(),
                progress=progress,
            )
    for what in added.created:
        click.echo(f"created {what}: {patient if what == 'patient' else wound}", err=True)
    if added.saved is None:
        click.echo(
            f"already stored: this sweep is visit {added.already_visit} of wound {added.wound_id}; nothing added",
            err=True,
        )
        click.echo(f"visit {added.already_visit}")
        return
    s = added.saved
    click.echo(
        f"stored: patient {patient}, wound {wound} (id {added.wound_id}), visit {s.visit_id}, "
        f"version {s.version} (measurement {s.measurement_id}), status {added.status}"
    )
    if added.status == "rejected":
        click.echo("rejected: the measurement is stored with its reasons; see `woundview export`", err=True)
        raise RunFailed()
