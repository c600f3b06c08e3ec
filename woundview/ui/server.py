"""Putting the app together: gates, TLS, the two servers, the live feed, the control socket.

:func:`start_app` is what ``woundview serve`` runs and what the tests start
in-process; it returns a :class:`RunningApp` with both URLs and a way to
issue new links and to stop.
"""

from __future__ import annotations

import html
import ipaddress
import json
import logging
import os
import socket
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import InputError
from .access import AccessConfig, AccessGate
from .controller import AppController, CaptureConfig
from .gated import GatedServer, ServeError, lan_address, start_gated_server
from .live import LiveConfig
from .pipeline import Pipeline

log = logging.getLogger(__name__)

CONTROL_SOCKET = "serve-control.sock"


@dataclass
class AppOptions:
    source: str = "phantom"
    host: str = "127.0.0.1"
    port: int = 8080
    viewer_port: int | None = None  # default: port + 1 (0 with port 0)
    cert: Path | None = None
    key: Path | None = None
    data: Path = Path("woundview-data")
    access: AccessConfig = field(default_factory=AccessConfig)
    live: LiveConfig = field(default_factory=LiveConfig)
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    #: keep results in the records store in ``data`` (else session folders there); PostgreSQL URL or None
    records: bool = True
    database: str | None = None
    #: the records store readable by this group (several stations on a shared folder); None: this user only
    shared_group: str | None = None


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def tls_context(opts: AppOptions) -> tuple[Any, str | None]:
    """(ssl context or None, fingerprint line or None): TLS whenever the app listens beyond loopback."""
    from .tls import ensure_self_signed, fingerprint_sha256, server_context

    if (opts.cert is None) != (opts.key is None):
        raise InputError("--cert and --key go together: give both or neither")
    if opts.cert is not None:
        return server_context(
            opts.cert, opts.key
        ), f"TLS certificate {opts.cert} (SHA-256 {fingerprint_sha256(opts.cert)})"
    if is_loopback(opts.host):
        return None, None
    names = ["localhost", "127.0.0.1", socket.gethostname(), lan_address()]
    if opts.host not in ("0.0.0.0", "::"):
        names.append(opts.host)
    cert, key, created = ensure_self_signed(opts.data / "tls", names)
    fp = fingerprint_sha256(cert)
    what = "made a self-signed" if created else "using the self-signed"
    return server_context(cert, key), (
        f"TLS: {what} certificate {cert}; check its SHA-256 fingerprint in the browser: {fp}"
    )


def about_html(about: dict[str, str], source: str) -> str:
    import viser

    rows = {
        "woundview": __version__,
        "viser": viser.__version__,
        **{k: v for k, v in about.items() if k.startswith("version ")},
    }
    vers = "".join(f"<li>{html.escape(k.replace('version ', ''))}: {html.escape(str(v))}</li>" for k, v in rows.items())
    model = html.escape(about.get("model", "segmentation model"))
    lic = html.escape(about.get("licence", "unknown licence")).rstrip(".")  # the sentence's own full stop follows
    data = html.escape(about.get("training_data", "not stated"))
    # said once: a licence text that says it already gets no second "(non-commercial use only)"
    nc = " (non-commercial use only)" if "NC" in lic and "non-commercial" not in lic.lower() else ""
    return f"""<div class='woundview-about'>
<p><img src='/woundview/logo.svg' alt='woundview' width='180'></p>
<p><b>Intended use.</b> woundview is a <b>measurement aid</b> for chronic wounds from a hand-held RGB-D sweep.
It is <b>not a validated medical device</b>: a clinician checks every outline and number, and the quality
status says when a result should not be used.</p>
<p><b>Segmentation model.</b> {model} — licence <b>{lic}</b>{nc}.
Trained on: {data.rstrip(".")}.</p>
<p><b>Source.</b> {html.escape(source)}</p>
<p><b>Versions.</b></p><ul>{vers}</ul>
<p><a href='/woundview/help.html' target='_blank'>Help: how to measure</a></p></div>"""


class RunningApp:
    def __init__(
        self,
        opts: AppOptions,
        controller: AppController,
        operator: GatedServer,
        viewer: GatedServer,
        feed: Any,
        source: Any,
        tls_note: str | None,
    ) -> None:
        self.opts = opts
        self.controller = controller
        self.operator = operator
        self.viewer = viewer
        self.feed = feed
        self.source = source
        self.tls_note = tls_note
        self._control: socket.socket | None = None
        self.views: tuple = ()
        self._stopped = threading.Event()

    def new_operator_link(self) -> str:
        return self.operator.gate.issue_link()

    def new_viewer_link(self) -> str:
        return self.viewer.gate.issue_link()

    def revoke_viewers(self) -> None:
        self.viewer.gate.revoke_all()
        self.viewer.close_all_connections()

    def serve_control_socket(self) -> None:
        """``woundview serve --new-link --data DIR`` asks here for a new operator link (a user-only Unix socket)."""
        path = self.opts.data / CONTROL_SOCKET
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            s.bind(str(path))
        finally:
            os.umask(old)
        s.listen(4)
        self._control = s

        def loop() -> None:
            while not self._stopped.is_set():
                try:
                    conn, _ = s.accept()
                except OSError:
                    return
                with conn:
                    try:
                        req = conn.recv(64).decode().strip()
                        if req == "new-operator-link":
                            conn.sendall((json.dumps({"operator": self.new_operator_link()}) + "\n").encode())
                    except OSError:
                        pass

        threading.Thread(target=loop, name="woundview-control", daemon=True).start()

    def stop(self) -> None:
        self._stopped.set()
        if self.feed is not None:
            self.feed.stop()
        if self._control is not None:
            self._control.close()
            try:
                (self.opts.data / CONTROL_SOCKET).unlink()
            except OSError:
                pass
        for s in (self.viewer, self.operator):
            try:
                s.stop()
            except Exception:
                log.debug("stop failed", exc_info=True)
        close = getattr(self.source, "close", None)
        if close:
            close()
        if self.controller.records is not None:
            self.controller.records.close()


def request_new_link(data: Path) -> str:
    path = Path(data) / CONTROL_SOCKET
    if not path.exists():
        raise ServeError(f"no running `woundview serve` found for data folder {data} ({path} is missing)")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.settimeout(5)
        s.connect(str(path))
        s.sendall(b"new-operator-link\n")
        reply = s.recv(4096).decode()
    except OSError as exc:
        raise ServeError(f"could not reach the running server through {path}: {exc}") from exc
    finally:
        s.close()
    try:
        return json.loads(reply)["operator"]
    except (json.JSONDecodeError, KeyError) as exc:
        raise ServeError(f"unexpected answer from the running server: {reply!r}") from exc


def start_app(opts: AppOptions, pipeline: Pipeline, *, source: Any | None = None) -> RunningApp:
    """Open the source, start both gated servers and the live feed.  Raises ServeError/InputError/DeviceError."""
    from ..phantom import is_phantom_spec, open_phantom
    from ..resources import static_dir
    from ..sources import open_source
    from .app import View
    from .live import LiveFeed

    if os.name == "posix":
        # everything this process writes (work files with wound photos, the certificate, exports) is the
        # user's (or the shared group's) only, whatever umask it was started with
        os.umask(0o077 if opts.shared_group is None else 0o027)
    opts.data.mkdir(parents=True, exist_ok=True)
    ssl_ctx, tls_note = tls_context(opts)
    if tls_note:
        log.warning(tls_note)
    vport = opts.viewer_port if opts.viewer_port is not None else (opts.port + 1 if opts.port else 0)
    if vport and vport == opts.port:
        raise InputError(f"--viewer-port must differ from --port (both {opts.port})")
    secure = ssl_ctx is not None
    op_gate = AccessGate("operator", secure_transport=secure, config=opts.access)
    vw_gate = AccessGate("viewer", secure_transport=secure, config=opts.access)
    static = static_dir()
    op = start_gated_server(
        op_gate,
        host=opts.host,
        port=opts.port,
        ssl_context=ssl_ctx,
        static_root=static,
        title="woundview",
        what="--port",
    )
    try:
        vw = start_gated_server(
            vw_gate,
            host=opts.host,
            port=vport,
            ssl_context=ssl_ctx,
            static_root=static,
            title="woundview viewer",
            what="--viewer-port",
        )
    except BaseException:
        op.stop()
        raise
    try:
        own_source = source is None
        if own_source:
            spec = opts.source
            if is_phantom_spec(spec):
                source = open_phantom(spec, realtime=True, loop=True)
            else:
                source = open_source(spec)
        records = None
        if opts.records:
            from .records import AppRecords

            records = AppRecords.open(opts.data, opts.database, opts.shared_group)
        replay = getattr(source, "kind", "") in ("phantom", "folder", "recording")
        max_frames = opts.capture.max_frames
        if replay and getattr(source, "frame_count", None):
            max_frames = int(source.frame_count)
        controller = AppController(
            measure=pipeline.measure,
            view=pipeline.view,
            remeasure=pipeline.remeasure,
            load=pipeline.load,
            segment=pipeline.segment,
            data_dir=opts.data,
            intrinsics=source.intrinsics,
            replay=replay,
            source_label=opts.source,
            device=dict(getattr(source, "metadata", {}) or {}),
            live=opts.live,
            capture=CaptureConfig(max_frames=max_frames),
            sweep_length=int(source.frame_count) if replay and getattr(source, "frame_count", None) else None,
            about={"version": __version__, **pipeline.about},
            records=records,
        )
        about = about_html(pipeline.about, opts.source)
        app = RunningApp(opts, controller, op, vw, None, source, tls_note)
        app.views = (
            View(
                op.server,
                controller,
                operator=True,
                about_html=about,
                viewer_gate=vw_gate,
                on_revoke_viewers=app.revoke_viewers,
            ),
            View(vw.server, controller, operator=False, about_html=about),
        )
        feed = LiveFeed(source, controller)
        app.feed = feed
        feed.start()
    except BaseException:
        vw.stop()
        op.stop()
        raise
    return app
