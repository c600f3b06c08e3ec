"""``woundview segment INPUT --out DIR``"""

from __future__ import annotations

import json
from pathlib import Path

import click

from ._common import Progress, user_errors


def _image_files(folder: Path) -> list[Path]:
    from ..segmentation import IMAGE_SUFFIXES

    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _parse_frames(value: str | None) -> list[int] | None:
    from ..errors import InputError

    if value is None:
        return None
    try:
        out = [int(v) for v in value.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--frames: expected comma-separated frame indices like 0,5,12, got {value!r}") from None
    if not out or min(out) < 0:
        raise InputError(f"--frames: expected non-negative frame indices, got {value!r}")
    return out


@click.command()
@click.argument("input_path", metavar="INPUT")
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Folder for the mask PNGs (0 background, 255 wound bed; same size and stem as each image).",
)
@click.option(
    "--model",
    "model_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Your own ONNX model (described by MODEL.onnx.json beside it or its metadata). "
    "Default: the shipped model (CC BY-NC, non-commercial use only).",
)
@click.option(
    "--crop",
    default="auto",
    show_default=True,
    help="auto: a second, full-resolution pass where the wound is small in the frame; "
    "none: one pass on the whole image; X,Y: around that pixel, keeping the wound there.",
)
@click.option("--frames", default=None, help="Captures only: comma-separated frame indices (default: all).")
@click.option(
    "--keep-unsure",
    is_flag=True,
    help="Keep predicted regions that fail the evidence test (both mirrored passes sure of the region's "
    "core, colour contrast to the skin around it); by default they are dropped as not a wound.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
def segment(
    input_path: str,
    out_dir: str,
    model_path: str | None,
    crop: str,
    frames: str | None,
    keep_unsure: bool,
    as_json: bool,
) -> None:
    """Segment the wound bed in images: one 8-bit mask PNG per image into --out.

    INPUT is an image file (png/jpg), a folder of images, or a capture (a capture
    folder with color/ and depth/, or a .db3/.bag recording; masks are named like
    its colour frames).
    """
    from ..sources import RECORDING_SUFFIXES

    src = Path(input_path)
    is_capture = (src.is_dir() and (src / "color").is_dir()) or src.suffix.lower() in RECORDING_SUFFIXES
    if frames is not None and not is_capture:
        raise click.UsageError("--frames applies to captures only")
    _segment(src, is_capture, Path(out_dir), model_path, crop, frames, as_json, keep_unsure)


@user_errors
def _segment(
    src: Path,
    is_capture: bool,
    out: Path,
    model_path: str | None,
    crop: str,
    frames: str | None,
    as_json: bool,
    keep_unsure: bool = False,
) -> None:
    from ..errors import CaptureError
    from ..io import write_mask
    from ..results import SegmentationSummary, SegmentedImage
    from ..segmentation import IMAGE_SUFFIXES, Segmenter, parse_crop, read_rgb_image

    crop_arg = parse_crop(crop)
    frame_list = _parse_frames(frames)
    seg = Segmenter(model_path, reject=None) if keep_unsure else Segmenter(model_path)

    # (name for the mask file, loader returning RGB)
    items: list[tuple[str, object]] = []
    if src.is_file() and src.suffix.lower() in IMAGE_SUFFIXES:
        items = [(src.stem, lambda p=src: read_rgb_image(p))]
    elif src.is_dir() and not (src / "color").is_dir():
        files = _image_files(src)
        if not files:
            raise CaptureError(f"{src}: no png/jpg images in this folder (nor a color/ folder of a capture)")
        items = [(p.stem, lambda p=p: read_rgb_image(p)) for p in files]
    elif is_capture:
        from ..sources import read_capture

        with Progress("reading") as progress:
            cap = read_capture(src, progress=progress)
        chosen = cap.frames if frame_list is None else [cap.frame_by_index(i) for i in frame_list]
        items = [(f.name, lambda f=f: f.color) for f in chosen]
    elif not src.exists():
        raise CaptureError(f"{src}: no such image, folder or capture")
    else:
        raise CaptureError(f"{src}: not an image ({', '.join(IMAGE_SUFFIXES)}), a folder of images or a capture")
    rows = []
    with Progress("segmenting") as progress:
        for n, (name, load) in enumerate(items):
            progress(name, n / len(items))
            rgb = load()
            r = seg.segment(rgb, crop=crop_arg, name=name)
            write_mask(out / f"{name}.png", r.mask)
            rows.append(
                SegmentedImage(
                    name=name,
                    width=int(rgb.shape[1]),
                    height=int(rgb.shape[0]),
                    wound_px=r.area_px,
                    wound_fraction=r.area_px / r.mask.size,
                    components=len(r.components),
                    passes=r.passes,
                    crop=list(r.crop) if r.crop else None,
                    rejected_regions=len(getattr(r, "rejected", []) or []),
                    markers_excluded=int(getattr(r, "markers", 0) or 0),
                    # how sure the model is of each kept region (core probability of both mirrored
                    # passes, colour contrast to the skin around it): see docs/segmentation.md
                    regions=list(getattr(r, "evidence", []) or []),
                )
            )
    found = sum(1 for r in rows if r.wound_px > 0)
    if as_json:
        summary = SegmentationSummary(str(seg.path), seg.spec.name, seg.spec.licence, str(out), rows)
        click.echo(json.dumps(summary.to_dict(), indent=2))
        return
    for r in rows:
        what = (
            f"{r.wound_px:8d} px ({100 * r.wound_fraction:5.2f} %), {r.components} region(s)"
            if r.wound_px
            else "      no wound found"
        )
        crop_s = f", crop {r.crop[0]},{r.crop[1]}-{r.crop[2]},{r.crop[3]}" if r.crop else ""
        click.echo(f"{r.name}: {what}, {r.passes} pass(es){crop_s}")
    click.echo(f"{len(rows)} image(s), wound found in {found}; masks in {out}")
