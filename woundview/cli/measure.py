"""``woundview measure CAPTURE --out DIR`` and ``woundview repeatability CAPTURE``.

Imports are lazy (inside the commands) so that ``--help`` and the whole run stay fast.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path

import click

from ..methods import ALL_MESHERS, REGISTRATION_METHODS
from ._common import Progress, RunFailed, capture_argument, user_errors


def _check_head(ctx, param, value):
    from ..errors import InputError
    from ..measure import parse_head_direction

    try:
        parse_head_direction(value)
    except InputError as exc:
        raise click.BadParameter(str(exc)) from None
    return value


def _check_ids(ctx, param, value):
    if value is None:
        return None
    try:
        ids = tuple(int(p) for p in value.split(",") if p.strip())
    except ValueError:
        raise click.BadParameter(f"{value!r}: expected comma-separated frame indices like 0,10,20,30") from None
    if not ids or any(i < 0 for i in ids):
        raise click.BadParameter(f"{value!r}: expected non-negative frame indices")
    return ids


def measure_options(fn):
    """The options ``measure``, ``repeatability`` and ``store add`` share, handed to the command as one
    ``options`` (:class:`~woundview.pipeline.options.MeasureOptions`; its ``filters`` left on)."""
    opts = [
        click.option(
            "--masks",
            "masks_dir",
            type=click.Path(file_okay=False, path_type=Path),
            help="Folder of wound masks named like the capture's frames (STEM.png); replaces the "
            "model and the capture's own masks/.",
        ),
        click.option("--keyframes", type=int, default=None, help="Number of keyframes (default 4)."),
        click.option(
            "--frame-ids", default=None, callback=_check_ids, help="Explicit keyframes, 0-based frame indices: i,j,k,l."
        ),
        click.option("--registration", type=click.Choice(REGISTRATION_METHODS), default="odometry", show_default=True),
        click.option(
            "--mesher",
            type=click.Choice(ALL_MESHERS),
            default="bspline",
            show_default=True,
            help="digs: a neural implicit surface, about 2 minutes of CPU (more on a busy machine); needs "
            'pip install -e ".[neural]" (torch).',
        ),
        click.option(
            "--model",
            type=click.Path(dir_okay=False),
            default=None,
            help="Segmentation model (ONNX); default: the shipped one. Unused when masks are given.",
        ),
        click.option(
            "--head-direction",
            default="image-up",
            show_default=True,
            callback=_check_head,
            help="Head-to-toe direction for length/width: image-up, image-down, image-left, image-right "
            "or X,Y,Z in the reference camera frame (OpenCV axes). Keep it the same at every visit.",
        ),
    ]

    @functools.wraps(fn)
    def with_options(*args, keyframes, frame_ids, registration, mesher, model, head_direction, **kwargs):
        from ..pipeline.options import MeasureOptions

        if keyframes is not None and frame_ids is not None:
            raise click.UsageError("give --keyframes or --frame-ids, not both")
        options = MeasureOptions(
            keyframes=keyframes,
            frame_ids=frame_ids,
            registration=registration,
            mesher=mesher,
            head_direction=head_direction,
            model=model,
        )
        return fn(*args, options=options, **kwargs)

    for o in reversed(opts):
        with_options = o(with_options)
    return with_options


def _load(capture: str, no_filters: bool, masks_dir: Path | None, progress):
    from ..sources import read_capture
    from ..sources.folder import load_masks_dir

    cap = read_capture(capture, filters=not no_filters, progress=progress)
    masks = load_masks_dir(masks_dir, cap.frames) if masks_dir is not None else None
    return cap, masks


def _fmt(v, unit):
    return "—" if v is None else f"{v:.2f} {unit}"


def _flag(q, *keys) -> str:
    """ "  [low confidence: max_depth_mm, …]" for the numbers of ``keys`` whose own status is not ok."""
    low = [k for k in keys if q.status_of(k) != "ok"]
    return f"  [{q.status_of(low[0]).replace('_', ' ')}: {', '.join(low)}]" if low else ""


@click.command()
@capture_argument
@click.option(
    "--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path), help="Output folder (created)."
)
@measure_options
@click.option("--json", "as_json", is_flag=True, help="Also print measurements.json on stdout.")
@click.pass_context
def measure(
    ctx,
    capture,
    no_filters,
    out_dir,
    masks_dir,
    options,
    as_json,
):
    """Measure the wound in CAPTURE (a capture folder or a .db3/.bag recording).

    Runs reconstruction → masks → label transfer → measurements and writes to DIR:
    measurements.json (schema woundview/measurements/1: perimeter, area, box extents, clinical length,
    width, depth and volume, each with a 1σ uncertainty; quality ok / low_confidence / rejected with
    reasons), mesh.ply and wound_bed.ply (metres, reference camera frame), poses.txt,
    reconstruction.json, boundary.json and masks/.

    Masks: --masks, else the capture's own masks/, else the segmentation model.
    Exit code 0 for ok and low_confidence, 1 for rejected (the reason on stderr).
    """
    _measure(capture, no_filters, out_dir, masks_dir, options, as_json)


@user_errors
def _measure(capture, no_filters, out_dir, masks_dir, options, as_json):
    from ..pipeline.measure import run_measure

    cfg = options.config()
    with Progress("measure") as progress:
        cap, masks = _load(capture, no_filters, masks_dir, progress)
        result = run_measure(cap, cfg, masks=masks, progress=progress)
        result.write(out_dir)
    d = result.to_json()
    if as_json:
        click.echo(json.dumps(d, indent=2, default=float))
    q = result.measurements.quality
    if q.status == "rejected":
        click.echo(f"rejected: {'; '.join(q.reasons)}", err=True)
        raise RunFailed()
    if not as_json:
        m = result.measurements
        u = m.uncertainty
        click.echo(f"status:     {q.status}" + (f"  ({'; '.join(q.reasons)})" if q.reasons else ""))
        click.echo(
            f"area:       {_fmt(m.area_mm2, 'mm²')} ± {u['area_mm2']:.2f} (SDC {m.area_sdc_mm2:.2f})"
            + _flag(q, "area_mm2")
        )
        click.echo(f"perimeter:  {_fmt(m.perimeter_mm, 'mm')} ± {u['perimeter_mm']:.2f}" + _flag(q, "perimeter_mm"))
        click.echo(
            f"L × W × D:  {m.length_mm:.1f} × {m.width_mm:.1f} × {m.max_depth_mm:.1f} mm "
            f"(head direction {options.head_direction})" + _flag(q, "length_mm", "width_mm", "max_depth_mm")
        )
        click.echo(f"volume:     {_fmt(m.volume_mm3, 'mm³')} ± {u['volume_mm3']:.1f}" + _flag(q, "volume_mm3"))
        click.echo(
            f"box:        {m.box_length_mm:.1f} × {m.box_width_mm:.1f} × {m.box_depth_mm:.1f} mm"
            + _flag(q, "box_length_mm", "box_width_mm", "box_depth_mm")
        )
        click.echo(f"written:    {out_dir}")
    elif q.reasons:
        click.echo(f"{q.status}: {'; '.join(q.reasons)}", err=True)


def repeat_frame_ids(n_frames: int, keyframes: int, runs: int) -> list[tuple[int, ...]]:
    """Run r (0-based) uses frames round(j·(n − runs)/(keyframes − 1)) + r, j = 0 … keyframes − 1.

    That is: ``keyframes`` evenly spaced frames over the first n − runs + 1 frames, shifted by r.
    """
    from ..errors import InputError

    if keyframes < 1 or runs < 1:
        raise InputError("--keyframes and --runs must be positive")
    span = n_frames - runs
    if span < keyframes - 1:
        raise InputError(
            f"the capture has {n_frames} frames: too few for {runs} runs of {keyframes} distinct keyframes"
        )
    base = [round(j * span / (keyframes - 1)) if keyframes > 1 else 0 for j in range(keyframes)]
    return [tuple(b + r for b in base) for r in range(runs)]


@click.command()
@capture_argument
@click.option("--runs", type=int, default=5, show_default=True, help="Number of repeats.")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Write repeatability.json (and run_R/ with each run's outputs) here.",
)
@measure_options
@click.option("--json", "as_json", is_flag=True, help="Print repeatability.json on stdout.")
@click.pass_context
def repeatability(
    ctx,
    capture,
    no_filters,
    runs,
    out_dir,
    masks_dir,
    options,
    as_json,
):
    if options.frame_ids is not None:
        raise click.UsageError("repeatability chooses the keyframes itself; --frame-ids is not accepted")
    if runs < 1:
        raise click.UsageError("--runs must be at least 1")
    _repeatability(capture, no_filters, runs, out_dir, masks_dir, options, as_json)


@user_errors
def _repeatability(capture, no_filters, runs, out_dir, masks_dir, options, as_json):
    """The reference paper's repeatability protocol on one sweep.

    Run r = 0 … RUNS−1 reconstructs and measures from its own keyframe set: KEYFRAMES (default 4)
    evenly spaced frames, frame round(j·(N − RUNS)/(KEYFRAMES − 1)) + r for j = 0 … KEYFRAMES−1, N the
    number of frames — the same spacing shifted by r frames (the sets are printed).  For each
    measurement it prints the mean, and the max and mean pairwise difference in its unit and relative
    to the mean (as in the paper's Table 3).

    Repeats from one sweep do NOT include repositioning the camera or the patient, nor re-segmenting
    another day's images: they understate the variation between clinical visits.
    """
    import dataclasses
    import itertools

    import numpy as np

    from ..io import write_json
    from ..pipeline.measure import run_measure
    from ..types import MEASUREMENT_KEYS

    k = options.keyframes or 4
    with Progress("repeatability") as progress:
        cap, masks = _load(capture, no_filters, masks_dir, progress)
        sets = repeat_frame_ids(len(cap), k, runs)
        rows = []
        for r, ids in enumerate(sets):
            click.echo(f"run {r}: frames {', '.join(map(str, ids))}", err=True)
            cfg = dataclasses.replace(options, keyframes=None, frame_ids=ids).config()
            res = run_measure(cap, cfg, masks=masks)
            if out_dir is not None:
                res.write(Path(out_dir) / f"run_{r}")
            m = res.measurements
            rows.append(
                {
                    "run": r,
                    "frame_ids": list(ids),
                    "status": m.quality.status,
                    "reasons": list(m.quality.reasons),
                    **m.values(),
                }
            )
    summary = {}
    for key in MEASUREMENT_KEYS:
        vals = np.array([row[key] for row in rows if row[key] is not None], float)
        if len(vals) < 2:
            summary[key] = {
                "mean": None if len(vals) == 0 else float(vals[0]),
                "max_pairwise": None,
                "mean_pairwise": None,
                "max_pairwise_pct": None,
                "mean_pairwise_pct": None,
                "n": len(vals),
            }
            continue
        diffs = np.array([abs(a - b) for a, b in itertools.combinations(vals, 2)])
        mean = float(vals.mean())

        def pct(x, mean=mean):
            return None if mean == 0 else float(100 * x / abs(mean))

        summary[key] = {
            "mean": mean,
            "max_pairwise": float(diffs.max()),
            "mean_pairwise": float(diffs.mean()),
            "max_pairwise_pct": pct(diffs.max()),
            "mean_pairwise_pct": pct(diffs.mean()),
            "n": int(len(vals)),
        }
    doc = {
        "schema": "woundview/repeatability/1",
        "capture": str(capture),
        "frames": len(cap),
        "runs": rows,
        "keyframe_rule": f"run r uses frames round(j*({len(cap)}-{runs})/({k}-1)) + r, j = 0..{k - 1}",
        "summary": summary,
        "note": "repeats from one sweep do not include repositioning the camera or the patient; "
        "they understate clinical variation",
    }
    if out_dir is not None:
        write_json(Path(out_dir) / "repeatability.json", doc)
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        click.echo(
            f"{'measurement':15s} {'mean':>10s} {'max pair':>10s} {'mean pair':>10s} {'max %':>7s} {'mean %':>7s}"
        )

        def f(x, w=10, p=2):
            return f"{'—':>{w}s}" if x is None else f"{x:{w}.{p}f}"

        for key, s in summary.items():
            click.echo(
                f"{key:15s} {f(s['mean'])} {f(s['max_pairwise'])} {f(s['mean_pairwise'])} "
                f"{f(s['max_pairwise_pct'], 7, 2)} {f(s['mean_pairwise_pct'], 7, 2)}"
            )
    ok = sum(1 for row in rows if row["status"] != "rejected")
    if ok < 2:
        click.echo(f"rejected: only {ok} of {runs} runs gave measurements", err=True)
        sys.exit(1)


repeatability.help = _repeatability.__doc__
