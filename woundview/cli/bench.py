"""``woundview bench …`` — benchmarks (accuracy and seconds), never part of the test run."""

from __future__ import annotations

from pathlib import Path

import click

from ..methods import ALL_MESHERS, REGISTRATION_METHODS
from ._common import Progress, user_errors


def _csv(choices):
    def parse(ctx, param, value):
        if value is None:
            return None
        items = tuple(v.strip() for v in value.split(",") if v.strip())
        bad = [v for v in items if v not in choices]
        if bad or not items:
            raise click.BadParameter(f"expected a comma-separated subset of {', '.join(choices)}, got {value!r}")
        return items

    return parse


@click.group()
def bench() -> None:
    """Benchmarks against the phantom's ground truth (tables in Markdown on stdout)."""


@bench.command("reconstruct")
@click.option(
    "--presets",
    default=None,
    callback=_csv(("pis3", "pis4", "sd", "heel", "flat", "bowl")),
    help="Comma-separated phantom presets (default: pis3,pis4,sd,heel,flat).",
)
@click.option("--frames", type=click.IntRange(min=4), default=40, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--registrations", default=None, callback=_csv(REGISTRATION_METHODS), help="Default: odometry,markers.")
@click.option(
    "--meshers",
    default=None,
    callback=_csv(ALL_MESHERS),
    help="Default: the four of the default install (digs needs the neural extra; minutes a cloud).",
)
@click.option("--no-yardsticks", is_flag=True, help="Leave out the single-frame and Open3D-out-of-the-box rows.")
@click.option(
    "--out",
    "out_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write the table (with the machine) to this Markdown file.",
)
def bench_reconstruct(presets, frames, seed, registrations, meshers, no_yardsticks, out_file) -> None:
    """Every registration x mesher on the phantom presets, with the two yardsticks."""
    _run(presets, frames, seed, registrations, meshers, no_yardsticks, out_file)


@user_errors
def _run(presets, frames, seed, registrations, meshers, no_yardsticks, out_file) -> None:
    from ..bench import machine
    from ..bench.reconstruct import PRESETS, format_table, run_reconstruction_benchmark
    from ..meshing import MESHERS

    if meshers and "digs" in meshers:  # before minutes of rendering, not after
        from ..neural_surface import require_neural

        require_neural()
    before = machine()
    with Progress("benchmark") as progress:
        rows = run_reconstruction_benchmark(
            presets or PRESETS,
            frames=frames,
            seed=seed,
            registrations=registrations or REGISTRATION_METHODS,
            meshers=meshers or MESHERS,
            yardsticks=not no_yardsticks,
            progress=progress,
        )
    after = machine()
    cmd = (
        f"woundview bench reconstruct --frames {frames} --seed {seed}"
        + (f" --presets {','.join(presets)}" if presets else "")
        + (f" --registrations {','.join(registrations)}" if registrations else "")
        + (f" --meshers {','.join(meshers)}" if meshers else "")
        + (" --no-yardsticks" if no_yardsticks else "")
    )
    text = (
        f"{format_table(rows)}\n\nCommand: `{cmd}`. Machine: {before['cpu']}, {before['cores']} cores, "
        f"Python {before['python']}; 1-minute load {before.get('load_1min', '?')} before and "
        f"{after.get('load_1min', '?')} after. AD, HD, HD90 in mm, raw (no ICP) unless stated; "
        f"max bed disp. = worst kept keyframe's mean wound-bed displacement (mm).\n"
    )
    click.echo(text)
    if out_file:
        Path(out_file).write_text(text)


@bench.command("measure")
@click.option(
    "--presets",
    default=None,
    callback=_csv(("pis3", "pis4", "sd", "heel", "flat")),
    help="Comma-separated phantom presets (default: pis3,pis4,sd,heel,flat).",
)
@click.option("--frames", type=click.IntRange(min=4), default=40, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--model", "model", is_flag=True, help="Also measure with the segmentation model's masks.")
@click.option("--no-baseline", is_flag=True, help="Leave out the Open3D-out-of-the-box rows.")
@click.option(
    "--workdir",
    type=click.Path(file_okay=False),
    default=None,
    help="Keep the rendered phantoms and outputs here (default: a temporary folder).",
)
@click.option(
    "--out",
    "out_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write the table (with the machine) to this Markdown file.",
)
@click.option(
    "--baseline-tree",
    "baseline_trees",
    multiple=True,
    type=click.Path(file_okay=False, exists=True),
    help="CPU comparison instead: time `measure` of this tree beside the woundview checkout in DIR "
    "(repeatable), interleaved in one run; prints process CPU seconds and ratios.",
)
@click.option(
    "--capture",
    "captures",
    multiple=True,
    type=click.Path(file_okay=False, exists=True),
    help="With --baseline-tree: these phantom captures instead of rendering the presets (repeatable).",
)
@click.option(
    "--masks",
    "cpu_masks",
    default="model",
    callback=_csv(("model", "gt")),
    show_default=True,
    help="With --baseline-tree: model (the segmentation model's masks), gt, or model,gt.",
)
@click.option(
    "--repeats",
    type=click.IntRange(min=1),
    default=3,
    show_default=True,
    help="With --baseline-tree: runs of each tree per capture.",
)
@user_errors
def bench_measure(
    presets, frames, seed, model, no_baseline, workdir, out_file, baseline_trees, captures, cpu_masks, repeats
) -> None:
    """The whole measure command per preset, timed and scored against ground truth (woundview/bench/measure.py).

    With --baseline-tree: the process CPU time of `measure` with this tree beside other checkouts instead."""
    from ..bench.measure import PRESETS, run_and_report, run_cpu_comparison

    if baseline_trees:
        cmd = (
            f"woundview bench measure --frames {frames} --seed {seed} --repeats {repeats} --masks "
            f"{','.join(cpu_masks)}"
            + "".join(f" --baseline-tree {b}" for b in baseline_trees)
            + "".join(f" --capture {c}" for c in captures)
            + (f" --presets {','.join(presets)}" if presets else "")
        )
        with Progress("benchmark") as progress:
            text = run_cpu_comparison(
                captures,
                baseline_trees,
                command=cmd,
                presets=presets or ("pis4",),
                frames=frames,
                seed=seed,
                masks=cpu_masks,
                repeats=repeats,
                workdir=workdir,
                progress=progress,
            )
        click.echo(text)
        if out_file:
            Path(out_file).write_text(text)
        return
    cmd = (
        f"woundview bench measure --frames {frames} --seed {seed}"
        + (f" --presets {','.join(presets)}" if presets else "")
        + (" --model" if model else "")
        + (" --no-baseline" if no_baseline else "")
    )
    with Progress("benchmark") as progress:
        text = run_and_report(
            presets or PRESETS,
            command=cmd,
            workdir=workdir,
            frames=frames,
            seed=seed,
            baseline=not no_baseline,
            model=model,
            progress=progress,
        )
    click.echo(text)
    if out_file:
        Path(out_file).write_text(text)


def _seeds(ctx, param, value):
    if value is None:
        return None
    out = []
    try:
        for part in value.split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                a, b = part.split("-", 1)
                out.extend(range(int(a), int(b) + 1))
            else:
                out.append(int(part))
    except ValueError:
        raise click.BadParameter(f"expected seeds like 2000-2039 or 1,5,9, got {value!r}") from None
    if not out:
        raise click.BadParameter("no seeds given")
    return out


@bench.command("family")
@click.option(
    "--members",
    type=click.IntRange(min=1),
    default=40,
    show_default=True,
    help="How many family members (seeds from --first-seed on), unless --seeds is given.",
)
@click.option("--seeds", default=None, callback=_seeds, help="Explicit seeds, e.g. 2000-2039 or 1,5,9.")
@click.option("--first-seed", type=int, default=2000, show_default=True)
@click.option(
    "--masks",
    type=click.Choice(["gt", "model"]),
    default="gt",
    show_default=True,
    help="gt: the phantoms' ground-truth masks; model: the shipped segmentation model's.",
)
@click.option(
    "--model",
    "model",
    type=click.Path(dir_okay=False, exists=True),
    default=None,
    help="With --masks model: this ONNX model instead of the shipped one (a candidate's verdicts).",
)
@click.option(
    "--frames",
    type=click.IntRange(min=4),
    default=40,
    show_default=True,
    help="Frames rendered per member (the member's own sweep, resampled).",
)
@click.option(
    "--named",
    default="undermined",
    help="Named members measured and listed apart (comma-separated presets; '' for none).",
)
@click.option(
    "--cache",
    type=click.Path(file_okay=False),
    default=None,
    help="Rendered members are kept here [default: ~/.cache/woundview/bench-family].",
)
@click.option(
    "--workdir", type=click.Path(file_okay=False), default=None, help="measure outputs go here [default: CACHE/runs]."
)
@click.option("--reuse", is_flag=True, help="Score existing measure outputs in WORKDIR instead of measuring again.")
@click.option(
    "--remeasure-from",
    "remeasure_from",
    type=click.Path(file_okay=False, exists=True),
    default=None,
    help="A past run's WORKDIR: transfer and measure its stored surfaces again with this code (no "
    "reconstruction; ground-truth masks only), writing to WORKDIR.",
)
@click.option(
    "--json",
    "json_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write every member's scores and the summary as JSON to this file.",
)
@click.option(
    "--out",
    "out_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write the tables to this Markdown file.",
)
@user_errors
def bench_family(
    members, seeds, first_seed, masks, model, frames, named, cache, workdir, reuse, remeasure_from, json_file, out_file
) -> None:
    """Verdicts over the phantom family: per number, error, ok, ok-but-outside, within-but-not-ok, 2σ coverage."""
    import json as _json

    from ..bench import machine
    from ..bench.family import default_cache, format_table, member_lines, run_family_bench, summarise

    seeds = seeds or list(range(first_seed, first_seed + members))
    cache_dir = Path(cache) if cache else default_cache()
    work = Path(workdir) if workdir else cache_dir / "runs"
    named_list = [n.strip() for n in (named or "").split(",") if n.strip()]
    before = machine()
    with Progress("bench family") as progress:
        scores, named_scores = run_family_bench(
            seeds,
            frames=frames,
            masks=masks,
            cache=cache_dir,
            workdir=work,
            reuse=reuse,
            named=named_list,
            progress=progress,
            remeasure_from=remeasure_from,
            model=model,
        )
    after = machine()
    summary = summarise(scores)
    span = f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else ",".join(map(str, seeds))
    cmd = f"woundview bench family --seeds {span} --masks {masks} --frames {frames}" + (
        f" --model {model}" if model else ""
    )
    if remeasure_from:
        cmd += f" --remeasure-from {remeasure_from}"
    text = format_table(summary, title=f"Family members {span} ({len(seeds)}), {masks} masks, {frames} frames:")
    text += "\n\n" + member_lines(scores)
    for n, s in named_scores.items():
        text += f"\n\nnamed member {n}: {s.status}" + (f" — {s.note}" if s.note else "")
    text += (
        f"\n\nCommand: `{cmd}`. Machine: {before['cpu']}, {before['cores']} cores; 1-minute load "
        f"{before.get('load_1min', '?')} before and {after.get('load_1min', '?')} after.\n"
    )
    click.echo(text)
    if out_file:
        Path(out_file).write_text(text)
    if json_file:
        Path(json_file).write_text(
            _json.dumps(
                {
                    "command": cmd,
                    "summary": summary,
                    "members": [s.to_dict() for s in scores],
                    "named": {k: v.to_dict() for k, v in named_scores.items()},
                },
                indent=1,
                default=float,
            )
        )
