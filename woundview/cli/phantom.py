"""``woundview phantom OUT``"""

from __future__ import annotations

import json

import click

from ._common import Progress, user_errors


def _presets() -> list[str]:
    from ..phantom.shapes import PRESETS

    return list(PRESETS)


@click.command()
@click.argument("out", metavar="OUT", type=click.Path(file_okay=False))
@click.option(
    "--wound",
    "preset",
    type=click.Choice(_presets()),
    default=None,
    help="Phantom preset [default: pis4]: pis3 (main + small second bed), pis4, sd (long deep "
    "dehiscence), heel (strongly curved), flat (planar ellipse, area = pi*a*b), bowl (paraboloid), "
    "undermined (a lip of skin overhanging the bed).",
)
@click.option(
    "--random",
    "family_seed",
    type=click.IntRange(min=0),
    default=None,
    metavar="SEED",
    help="A member of the phantom family instead of a preset: wound, skin tone, sweep and frame count "
    "drawn from the published distributions (docs/phantom-family.md) by SEED; --skin and --frames "
    "override the drawn ones. The drawn parameters go to OUT/gt/family.json.",
)
@click.option(
    "--skin",
    type=click.Choice(["light", "medium", "dark"]),
    default=None,
    help="Skin tone [default: medium; with --random the drawn one].",
)
@click.option(
    "--markers/--no-markers",
    default=True,
    show_default=True,
    help="Two ArUco markers (DICT_4X4_50, ids 0 and 1, 13 mm) on opposite sides of the wound.",
)
@click.option(
    "--frames",
    type=click.IntRange(1, 3000),
    default=None,
    help="Frames along the hand-held arc [default: 40; with --random the drawn count] (40: 3-9 degrees "
    "apart; 300: a 10 s sweep at 30 fps).",
)
@click.option(
    "--seed",
    type=int,
    default=None,
    help="Seed of the camera path, noise and texture [default: 0] (the wound's shape belongs to the "
    "preset). Not with --random, whose SEED draws everything.",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["folder", "db3"]),
    default="folder",
    show_default=True,
    help="folder: OUT is a capture folder (color/, depth/, camera_intrinsic.json); "
    "db3: OUT/capture.db3, a RealSense recording.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the capture path and the ground truth as JSON.")
@user_errors
def phantom(
    out: str,
    preset: str | None,
    family_seed: int | None,
    skin: str | None,
    markers: bool,
    frames: int | None,
    seed: int | None,
    fmt: str,
    as_json: bool,
) -> None:
    """Render a synthetic wound phantom with exact ground truth into OUT.

    OUT gets the capture (a capture folder, or OUT/capture.db3 with --format
    db3) and OUT/gt/: masks/ (one PNG per frame), poses.txt (T_world_camera,
    16 numbers a line), surface.ply, wound_bed.ply and measurements.json.
    The ground-truth masks are not put in OUT/masks/, so measuring the phantom
    runs the segmenter unless you pass --masks OUT/gt/masks.

    OUT must be new, empty, or an earlier phantom output (which is replaced);
    any other non-empty folder is refused.
    """
    from pathlib import Path

    from ..phantom import write_phantom
    from ..types import MEASUREMENT_KEYS

    if family_seed is not None:
        if preset is not None or seed is not None:
            raise click.UsageError("--random draws the wound and the sweep: not with --wound or --seed")
        from ..phantom.family import member_name, write_member

        preset = member_name(family_seed)
        with Progress(f"phantom {preset}") as progress:
            path = write_member(
                out, family_seed, frames=frames, markers=markers, skin=skin, format=fmt, progress=progress
            )
        fam = json.loads((Path(out) / "gt" / "family.json").read_text())
        frames, skin, seed = fam["frames"], fam["skin_tone"], family_seed
    else:
        preset = preset or "pis4"
        frames = 40 if frames is None else frames
        seed = 0 if seed is None else seed
        skin = skin or "medium"
        with Progress(f"phantom {preset}") as progress:
            path = write_phantom(
                out, preset=preset, frames=frames, seed=seed, skin=skin, markers=markers, format=fmt, progress=progress
            )

    gt = json.loads((Path(out) / "gt" / "measurements.json").read_text())
    if as_json:
        click.echo(
            json.dumps(
                {
                    "capture": str(path),
                    "ground_truth": str(Path(out) / "gt"),
                    **{k: gt[k] for k in MEASUREMENT_KEYS},
                    "other_beds": gt["other_beds"],
                    **({"family": gt["phantom"]["family"]} if "family" in gt["phantom"] else {}),
                    **({"undermining": gt["undermining"]} if "undermining" in gt else {}),
                },
                indent=2,
            )
        )
        return
    click.echo(
        f"capture:       {path}  ({frames} frames, {preset}, {skin} skin, "
        f"{'markers' if markers else 'no markers'}, seed {seed})"
    )
    click.echo(f"ground truth:  {Path(out) / 'gt'}")
    click.echo(f"perimeter:     {gt['perimeter_mm']:.1f} mm")
    click.echo(f"area:          {gt['area_mm2']:.1f} mm2 ({gt['area_mm2'] / 100:.2f} cm2)")
    click.echo(
        f"L x W x D:     {gt['length_mm']:.1f} x {gt['width_mm']:.1f} x {gt['max_depth_mm']:.1f} mm "
        f"(length head to toe, along the skin; depth below the skin)"
    )
    click.echo(f"mean depth:    {gt['mean_depth_mm']:.2f} mm")
    click.echo(f"volume:        {gt['volume_mm3']:.0f} mm3 ({gt['volume_mm3'] / 1000:.2f} ml)")
    click.echo(
        f"box:           {gt['box_length_mm']:.1f} x {gt['box_width_mm']:.1f} x {gt['box_depth_mm']:.1f} mm "
        f"(minimum-volume box)"
    )
    if "undermining" in gt:
        um = gt["undermining"]
        click.echo(
            f"undermined:    {um['covered_area_mm2']:.1f} mm2 of the bed under a lip reaching "
            f"{um['max_undermining_mm']:.1f} mm in (measuring under it is out of scope)"
        )
    if "family" in gt["phantom"]:
        click.echo(f"drawn:         {Path(out) / 'gt' / 'family.json'} ({gt['phantom']['family']['sweep']} sweep)")
    ob = gt["other_beds"]
    if ob["count"]:
        click.echo(f"other beds:    {ob['count']} ({', '.join(f'{a:.1f} mm2' for a in ob['area_mm2'])})")
