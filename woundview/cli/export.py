"""``woundview export SOURCE --format F --out FILE``: FHIR, CSV, JSON, PLY, GLB, a printable report or a PDF."""

from __future__ import annotations

import click

from ._common import user_errors

FORMATS = ("fhir", "csv", "json", "ply", "glb", "report", "pdf")


@click.command("export")
@click.argument("source", metavar="SOURCE")
@click.option(
    "--format",
    "fmt",
    type=click.Choice(FORMATS),
    required=True,
    help="fhir: R4 Bundle (Wound size panel); csv: one row per measurement; json: versioned, with "
    "provenance; ply: mesh in OpenCV camera axes; glb: mesh in glTF +Y-up axes; report: one-page HTML; pdf: one-page PDF for the chart.",
)
@click.option("--out", "out", type=click.Path(dir_okay=False, writable=True), required=True, help="File to write.")
@click.option(
    "--deidentify",
    is_flag=True,
    help="Drop names, record numbers, dates but the year, device serial numbers and image metadata.",
)
@click.option(
    "--versions",
    type=click.Choice(["current", "all"]),
    default="current",
    show_default=True,
    help="wound:ID / visit:ID as csv or json: every version of each visit (an old pipeline's numbers "
    "beside a re-analysis's), with columns current, label, reanalysis_of_version, pipeline_fingerprint.",
)
@click.option(
    "--data",
    "data_dir",
    type=click.Path(file_okay=False),
    help="Data folder of the store (default: $WOUNDVIEW_DATA or the user's data folder).",
)
@click.option(
    "--database", "database_url", metavar="URL", help="PostgreSQL URL of a shared store (capture files stay in --data)."
)
@user_errors
def export(
    source: str, fmt: str, out: str, deidentify: bool, versions: str, data_dir: str | None, database_url: str | None
) -> None:
    """Export SOURCE: a `woundview measure` output folder, or wound:ID / visit:ID in the store.

    A rejected measurement is not exported as FHIR (exit 1 with the reasons);
    CSV and JSON keep it with its status.
    """
    from ..export import export_from_store, export_source, write_export

    if source.startswith(("wound:", "visit:")):
        from ..records import Actor, open_store

        # the files this export uses are re-hashed by the export itself: no need to hash the whole store
        with open_store(data_dir, database_url, actor=Actor("cli", "system", "command line"), verify="exists") as store:
            path = export_from_store(store, source, fmt, out, deidentify=deidentify, versions=versions)
    else:
        if data_dir or database_url:
            click.echo("note: --data/--database are not used for a measure output folder", err=True)
        if versions != "current":
            click.echo("note: --versions is for wound:ID and visit:ID in the store", err=True)
        path = write_export(export_source(source), fmt, out, deidentify=deidentify)
    click.echo(str(path))
