"""``woundview serve``: the clinic web app (operator and viewer), closed to everyone without a link.

stdout carries exactly two lines, ``operator: URL`` and ``viewer: URL``
(single-use links); everything else goes to stderr.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from pathlib import Path

import click

from ._common import user_errors


@click.command("serve")
@click.option(
    "--source",
    default="phantom",
    show_default=True,
    metavar="phantom[:PRESET]|realsense|PATH",
    help="Frame source: the synthetic phantom (replays a rendered sweep at camera speed), a live "
    "RealSense, or a capture folder / recording.",
)
@click.option(
    "--host", default="127.0.0.1", show_default=True, help="Interface to listen on. Anything but loopback turns TLS on."
)
@click.option(
    "--port", default=8080, show_default=True, type=click.IntRange(0, 65535), help="Operator port (0: any free port)."
)
@click.option(
    "--viewer-port", type=click.IntRange(0, 65535), default=None, help="Viewer (read-only) port [default: --port + 1]."
)
@click.option(
    "--cert",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="TLS certificate (PEM), e.g. the clinic's. Without it, beyond loopback, a self-signed one is made.",
)
@click.option("--key", type=click.Path(dir_okay=False, path_type=Path), default=None, help="TLS private key (PEM).")
@click.option(
    "--data",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Data folder: the records store (woundview.sqlite and files/), work files, the self-signed "
    "certificate [default: $WOUNDVIEW_DATA, else the user's data folder]. Session folders of "
    "earlier versions found in DIR/sessions are imported on start.",
)
@click.option(
    "--database",
    metavar="URL",
    default=None,
    help="PostgreSQL URL for a clinic with several stations (default: SQLite in the data folder).",
)
@click.option(
    "--allowed-origin",
    multiple=True,
    metavar="URL",
    help="Extra Origin accepted on websocket upgrades, e.g. a TLS reverse proxy's https://wounds.example.",
)
@click.option(
    "--shared-group",
    metavar="GROUP",
    default=None,
    help="Make the records store readable by GROUP (several stations on one shared folder): folders "
    "2750, files 0640. Default: this user only (0700/0600), whatever the umask.",
)
@click.option(
    "--new-link",
    is_flag=True,
    help="Ask the server already running on --data for a new operator link, print it and exit.",
)
def serve(source, host, port, viewer_port, cert, key, data, database, allowed_origin, shared_group, new_link) -> None:
    """Serve the app: live view, guided capture, 3D result, corrections, sessions.

    Open the printed operator link on the tablet (each link works once); the
    viewer link is for a remote colleague who watches without controls.
    Press Enter in this terminal for a new operator link.
    """
    _serve(source, host, port, viewer_port, cert, key, data, database, allowed_origin, new_link, shared_group)


@user_errors
def _serve(
    source, host, port, viewer_port, cert, key, data, database, allowed_origin, new_link, shared_group=None
) -> None:
    from ..records.store import default_data_dir

    data = Path(data) if data is not None else default_data_dir()
    out = sys.stdout
    if new_link:
        from ..ui.server import request_new_link

        click.echo(f"operator: {request_new_link(data)}", file=out)
        return
    # stdout is reserved for the two links: every library print (viser's banner) goes to stderr.
    sys.stdout = sys.stderr
    from dataclasses import replace

    from ..ui.pipeline import default_pipeline
    from ..ui.server import AppOptions, start_app

    opts = AppOptions(
        source=source,
        host=host,
        port=port,
        viewer_port=viewer_port,
        cert=cert,
        key=key,
        data=data,
        database=database,
        shared_group=shared_group,
    )
    opts.access = replace(opts.access, allowed_origins=tuple(allowed_origin))
    click.echo("loading the pipeline…", err=True)
    pipeline = default_pipeline()
    app = start_app(opts, pipeline)
    app.serve_control_socket()
    if app.tls_note:
        click.echo(app.tls_note, err=True)
    click.echo(f"operator: {app.new_operator_link()}", file=out)
    click.echo(f"viewer: {app.new_viewer_link()}", file=out)
    out.flush()
    # from here on file descriptor 1 is stderr too: native code writes to it directly (Open3D reports tensors
    # still allocated when the process ends — a pipeline run stopped half-way — to stdout, from a C++ destructor
    # after Python has finished), and stdout must keep exactly the two links
    try:
        os.dup2(sys.stderr.fileno(), out.fileno())
    except (OSError, ValueError, AttributeError):  # no real descriptors (an embedding host): nothing native to fear
        pass
    click.echo("Each link works once. Press Enter here for a new operator link; Ctrl-C stops the server.", err=True)

    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    if sys.stdin is not None and sys.stdin.isatty():

        def keys() -> None:
            for _line in sys.stdin:
                click.echo(f"operator: {app.new_operator_link()}", err=True)

        threading.Thread(target=keys, daemon=True).start()
    try:
        while not done.wait(0.5):
            pass
    finally:
        click.echo("stopping…", err=True)
        app.stop()
