"""``woundview info CAPTURE``"""

from __future__ import annotations

import json

import click
import numpy as np

from ._common import Progress, capture_argument, user_errors


@click.command()
@capture_argument
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON on stdout.")
@user_errors
def info(capture: str, no_filters: bool, as_json: bool) -> None:
    """Describe a capture: source kind, frames, resolution, intrinsics, depth, device."""
    from ..sources import read_capture

    with Progress("reading") as progress:
        cap = read_capture(capture, filters=not no_filters, progress=progress)
    K = cap.intrinsics
    valid = np.array([f.valid_depth_fraction() for f in cap.frames])
    depths = np.concatenate([f.depth_m[f.depth_m > 0][::97] for f in cap.frames])
    d = {
        "source_kind": cap.source_kind,
        "path": cap.source_path,
        "frames": len(cap),
        "complete": cap.complete,
        "resolution": [K.width, K.height],
        "intrinsics": {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy},
        "depth_scale_units_per_m": cap.depth_scale,
        "valid_depth_fraction": {"mean": float(valid.mean()), "min": float(valid.min())},
        "depth_range_m": [float(np.percentile(depths, 1)), float(np.percentile(depths, 99))] if depths.size else None,
        "masks": len(cap.masks),
        "device": cap.device,
    }
    if as_json:
        click.echo(json.dumps(d, indent=2))
        return
    click.echo(f"source:        {d['source_kind']}  {d['path']}")
    click.echo(f"frames:        {d['frames']}{'' if cap.complete else '  (INCOMPLETE: the capture was cut short)'}")
    click.echo(f"resolution:    {K.width} x {K.height}")
    click.echo(f"intrinsics:    fx={K.fx:.2f} fy={K.fy:.2f} cx={K.cx:.2f} cy={K.cy:.2f} (pixels)")
    click.echo(f"depth scale:   {cap.depth_scale:g} units per metre ({1000.0 / cap.depth_scale:g} mm per unit)")
    click.echo(
        f"valid depth:   {100 * valid.mean():.1f} % of pixels on average (lowest frame {100 * valid.min():.1f} %)"
    )
    if d["depth_range_m"]:
        click.echo(f"depth range:   {d['depth_range_m'][0]:.3f} - {d['depth_range_m'][1]:.3f} m (1st-99th percentile)")
    click.echo(f"masks:         {len(cap.masks)} frame(s)")
    for k, v in cap.device.items():
        click.echo(f"device {k}: {v}")
