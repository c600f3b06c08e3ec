"""``woundview reconstruct CAPTURE --out DIR``"""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..markers import MARKER_DICTIONARY
from ..methods import ALL_MESHERS, REGISTRATION_METHODS
from ._common import Progress, capture_argument, user_errors


def parse_frame_ids(ctx, param, value: str | None) -> tuple[int, ...] | None:
    """``"0,13,26,39"`` → (0, 13, 26, 39); a usage error names the bad value."""
    if value is None:
        return None
    try:
        ids = tuple(int(v) for v in value.split(",") if v.strip())
    except ValueError:
        raise click.BadParameter(
            f"expected comma-separated frame indices like 0,13,26,39, got {value!r}", param_hint="--frame-ids"
        ) from None
    if not ids:
        raise click.BadParameter("expected at least one frame index", param_hint="--frame-ids")
    if min(ids) < 0:
        raise click.BadParameter(f"frame indices are 0-based and non-negative, got {value!r}", param_hint="--frame-ids")
    if len(set(ids)) != len(ids):
        raise click.BadParameter(f"each frame may be named once, got {value!r}", param_hint="--frame-ids")
    return ids


@click.command()
@capture_argument
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Folder for mesh.ply, poses.txt and reconstruction.json (created if needed).",
)
@click.option(
    "--keyframes",
    type=click.IntRange(min=1),
    default=None,
    help="Number of evenly spaced keyframes (default 4; the first is the reference).",
)
@click.option(
    "--frame-ids",
    default=None,
    callback=parse_frame_ids,
    help="Comma-separated 0-based frame indices to use instead; the first is the reference.",
)
@click.option(
    "--registration",
    type=click.Choice(REGISTRATION_METHODS),
    default="odometry",
    show_default=True,
    help="RGB-D odometry tracked through the sweep, or two ArUco markers beside the wound.",
)
@click.option(
    "--mesher",
    type=click.Choice(ALL_MESHERS),
    default="bspline",
    show_default=True,
    help="digs: a neural implicit surface, about 2 minutes of CPU (more on a busy machine); needs "
    'pip install -e ".[neural]" (torch).',
)
@click.option(
    "--masks",
    "masks_dir",
    type=click.Path(),
    default=None,
    help="Folder of PNG wound masks named like the capture's frames (e.g. a phantom's gt/masks). "
    "Default: the capture's own masks/, else a centred region.",
)
@click.option("--marker-dictionary", default=MARKER_DICTIONARY, show_default=True, help="ArUco dictionary.")
@click.option("--marker-side-mm", type=float, default=13.0, show_default=True, help="Printed marker side length.")
@click.option("--json", "as_json", is_flag=True, help="Print reconstruction.json on stdout.")
def reconstruct(
    capture: str,
    no_filters: bool,
    out_dir: str,
    keyframes: int | None,
    frame_ids: tuple | None,
    registration: str,
    mesher: str,
    masks_dir: str | None,
    marker_dictionary: str,
    marker_side_mm: float,
    as_json: bool,
) -> None:
    """Reconstruct the wound surface of CAPTURE as a mesh.

    Writes DIR/mesh.ply (metres, camera frame of the reference keyframe, OpenCV
    axes), DIR/poses.txt (per kept keyframe: its frame index and the 16 numbers
    of T_reference_keyframe) and DIR/reconstruction.json (keyframes kept and
    dropped with reasons, fitness/RMSE, seconds per stage).
    """
    if keyframes is not None and frame_ids is not None:
        raise click.UsageError("give either --keyframes or --frame-ids, not both")
    if marker_side_mm <= 0:
        raise click.BadParameter(
            f"expected a positive length in mm, got {marker_side_mm}", param_hint="--marker-side-mm"
        )
    masks_path = Path(masks_dir) if masks_dir is not None else None
    if masks_path is not None and not masks_path.is_dir():
        raise click.BadParameter(f"{masks_path}: not a folder", param_hint="--masks")
    _run(
        capture,
        no_filters,
        Path(out_dir),
        keyframes,
        frame_ids,
        registration,
        mesher,
        masks_path,
        marker_dictionary,
        marker_side_mm,
        as_json,
    )


@user_errors
def _run(
    capture: str,
    no_filters: bool,
    out_dir: Path,
    keyframes: int | None,
    ids: tuple | None,
    registration: str,
    mesher: str,
    masks_path: Path | None,
    marker_dictionary: str,
    marker_side_mm: float,
    as_json: bool,
) -> None:
    from ..pipeline.reconstruct import ReconstructConfig, run_reconstruction
    from ..sources import read_capture
    from ..sources.folder import load_masks_dir

    cfg = ReconstructConfig(
        keyframes=keyframes or 4,
        frame_ids=ids,
        registration=registration,
        mesher=mesher,
        marker_dictionary=marker_dictionary,
        marker_side_m=marker_side_mm / 1000.0,
    )
    with Progress("reading") as progress:
        cap = read_capture(capture, filters=not no_filters, progress=progress)
    masks = load_masks_dir(masks_path, cap.frames) if masks_path is not None else None
    with Progress("reconstructing") as progress:
        rec = run_reconstruction(cap, cfg, masks=masks, progress=progress)
    out = rec.write(out_dir)
    for w in rec.warnings:
        click.echo(f"warning: {w}", err=True)
    d = rec.to_json()
    if as_json:
        click.echo(json.dumps(d, indent=2))
        return
    kept = ", ".join(str(k.index) for k in rec.kept)
    click.echo(f"reference frame: {rec.reference_frame}")
    click.echo(f"keyframes kept:  {kept} ({len(rec.kept)} of {len(rec.keyframes)})")
    for k in rec.keyframes:
        if not k.kept:
            click.echo(f"dropped {k.index}:     {k.reason}")
    click.echo(f"mesh:            {rec.mesh.n_vertices} vertices, {rec.mesh.n_faces} faces ({mesher})")
    if rec.fit_residual_m is not None:
        click.echo(f"fit residual:    {1000 * rec.fit_residual_m:.3f} mm RMS")
    click.echo(
        "seconds:         "
        + ", ".join(f"{k} {v:.2f}" for k, v in rec.timings_s.items() if not k.startswith("registration_"))
    )
    click.echo(f"written:         {out / 'mesh.ply'}, {out / 'poses.txt'}, {out / 'reconstruction.json'}")
