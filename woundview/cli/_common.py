"""What every subcommand shares: error handling, progress bars, capture options."""

from __future__ import annotations

import functools
import logging
import sys
from collections.abc import Callable
from pathlib import Path

import click

from ..errors import WoundviewError

log = logging.getLogger("woundview.cli")


class RunFailed(Exception):
    """Raised by a command to exit with status 1 after it has said why."""


def user_errors(fn: Callable) -> Callable:
    """Turn the project's errors (and file errors) into one line on stderr and exit code 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except RunFailed:
            sys.exit(1)
        except click.ClickException:  # a usage error found inside the command: click prints it, exit 2
            raise
        except (WoundviewError, OSError) as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(1)
        except KeyboardInterrupt as exc:  # a long step may say where it stopped (DiGSInterrupted)
            click.echo(f"interrupted: {exc}" if str(exc) else "interrupted", err=True)
            sys.exit(130)
        except MemoryError:
            click.echo("error: out of memory", err=True)
            sys.exit(1)
        except Exception as exc:
            log.debug("unexpected error", exc_info=True)
            click.echo(f"error: internal error ({type(exc).__name__}: {exc}); run with -vv for details", err=True)
            sys.exit(1)

    return wrapper


class Progress:
    """A progress callback ``(message, fraction)`` drawn as a tqdm bar on stderr."""

    def __init__(self, desc: str = "", enabled: bool | None = None) -> None:
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._bar = None
        if self.enabled:  # tqdm only for a bar that is drawn: importing it costs ≈ 0.08 s CPU (importlib.metadata)
            from tqdm import tqdm

            self._bar = tqdm(
                total=1000,
                desc=desc,
                file=sys.stderr,
                leave=False,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {postfix}",
            )

    def __call__(self, message: str, fraction: float) -> None:
        if not self.enabled:
            return
        self._bar.set_postfix_str(message)
        self._bar.n = int(max(0.0, min(1.0, fraction)) * 1000)
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def capture_argument(fn: Callable) -> Callable:
    fn = click.argument("capture", metavar="CAPTURE")(fn)
    fn = click.option(
        "--no-filters",
        is_flag=True,
        help="RealSense recordings: do not apply the spatial/temporal/hole-filling filters.",
    )(fn)
    return fn


def store_options(fn: Callable) -> Callable:
    """``--data`` and ``--database``, as every command that opens the records store takes them."""
    fn = click.option(
        "--database",
        "database_url",
        metavar="URL",
        default=None,
        help="PostgreSQL URL of a shared store (default: SQLite in the data folder).",
    )(fn)
    fn = click.option(
        "--data",
        "data_dir",
        type=click.Path(file_okay=False, path_type=Path),
        default=None,
        help="Data folder of the store [default: $WOUNDVIEW_DATA, else the user's data folder].",
    )(fn)
    return fn


def open_cli_store(data_dir: Path | None, database_url: str | None, *, actor, create: bool, verify: str = "exists"):
    """The store; without ``create``, a missing SQLite store is an error instead of a new empty one."""
    from ..records import open_store
    from ..records.store import DB_NAME, StoreError, default_data_dir

    data_dir = Path(data_dir) if data_dir is not None else default_data_dir()
    if database_url is None and not create and not (data_dir / DB_NAME).is_file():
        raise StoreError(
            f"{data_dir / DB_NAME}: no records store there (check --data; `woundview store add`, "
            f"`woundview users add` or `woundview serve --data {data_dir}` creates one)"
        )
    if data_dir.exists() and not data_dir.is_dir():
        raise StoreError(f"{data_dir}: not a folder")
    return open_store(data_dir, database_url, actor=actor, verify=verify)


def cli_actor(command: str):
    """Who a command acts as in the audit log: ``woundview <command> (<login name>)`` from ``command line``."""
    import getpass

    from ..records import Actor

    try:
        who = getpass.getuser()
    except (KeyError, OSError):  # no user name for this uid (a container)
        who = "unknown"
    return Actor(f"woundview {command} ({who})", "system", "command line")
