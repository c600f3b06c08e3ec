"""The ``woundview`` command: a thin layer over the library.

Each subcommand lives in its own module and is imported only when it runs,
so that ``woundview measure`` does not pay for viser or onnxruntime imports
it does not need.  Exit codes: 0 success, 1 failed run (a readable one-line
error on stderr, never a traceback), 2 bad usage.
"""

from __future__ import annotations

import importlib
import importlib.util

import click

from .. import __version__
from .._scipy import install as _quiet_scipy_docs

# the command's processes only (a library import leaves SciPy as it is): SciPy imported without formatting its
# array-API docstrings, ≈ 0.25 s CPU of every measure (woundview/_scipy.py)
_quiet_scipy_docs()

#: subcommand name → "module:function" (modules under woundview.cli)
COMMANDS = {
    "phantom": "phantom:phantom",
    "info": "info:info",
    "reconstruct": "reconstruct:reconstruct",
    "segment": "segment:segment",
    "measure": "measure:measure",
    "repeatability": "measure:repeatability",
    "serve": "serve:serve",
    "export": "export:export",
    "bench": "bench:bench",
    "users": "users:users",
    "store": "store:store",
    "reanalyze": "reanalyze:reanalyze",
}


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        names = []
        for name, target in COMMANDS.items():
            if importlib.util.find_spec(f"woundview.cli.{target.split(':')[0]}") is not None:
                names.append(name)
        return names

    def get_command(self, ctx, name):
        target = COMMANDS.get(name)
        if target is None:
            return None
        mod, fn = target.split(":")
        try:
            module = importlib.import_module(f"woundview.cli.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name == f"woundview.cli.{mod}":
                return None
            raise
        return getattr(module, fn)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="woundview")
@click.option("-v", "--verbose", count=True, help="More log output on stderr (-v info, -vv debug).")
def main(verbose: int) -> None:
    """Measure chronic wounds without touching them, from an RGB-D sweep.

    CAPTURE, wherever a command takes one, is a capture folder (Open3D layout)
    or a RealSense .db3/.bag recording.
    """
    import logging

    from ..logredact import install

    install()  # no link code, cookie or typed secret in any log line, whatever the level (-vv included)
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
