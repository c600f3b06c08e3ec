"""A viser server whose every request and websocket passes the access gate first.

viser 1.1.1 starts its server with ``websockets.asyncio.server.serve(ws_handler,
host, port, process_request=viser_http_server, ...)`` inside
``viser.infra._infra`` and offers no public hook on the handshake.  We give
that module a ``websockets`` whose ``asyncio.server.serve`` is ours: while one
of our servers is being built, the call is rewritten to

* serve on a socket we bound ourselves (so a busy port is an error here, not
  a silent move to the next port as viser does),
* use our TLS context,
* run :meth:`AccessGate.decide` before viser's static-file handler,
* cap incoming message size (viser accepts 50 MiB),
* wrap the websocket handler so that each connection is tied to its session:
  messages refresh the session, and a revoked or expired session is closed.

If a viser upgrade stops calling ``serve`` this way the hook is never reached:
:func:`start_gated_server` notices, stops the server and raises — it fails
closed.  viser and websockets are pinned exactly for this reason, and
``tests/test_security_gate.py`` fails if an unauthenticated request gets through.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import logging
import socket
import ssl
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from ..errors import WoundviewError
from .access import AccessGate

log = logging.getLogger(__name__)

#: versions whose internals this module was written against (the gate is tested on them)
PINNED = {"viser": "1.1.1", "websockets": "16.1.1"}
#: incoming websocket message cap: the client sends camera poses, GUI values and clicks, never files
MAX_INCOMING_BYTES = 1 << 20
WATCHDOG_PERIOD_S = 2.0


class ServeError(WoundviewError):
    """The app server cannot start as asked (busy port, wrong library version, TLS files)."""


def check_versions() -> None:
    import viser
    import websockets

    found = {"viser": viser.__version__, "websockets": websockets.__version__}
    if found != PINNED:
        raise ServeError(f"the access gate is written for viser {PINNED['viser']} and websockets "
                         f"{PINNED['websockets']}, found viser {found['viser']} and websockets "
                         f"{found['websockets']}; refusing to serve without it (reinstall the pinned versions)")


def bind_socket(host: str, port: int, what: str) -> socket.socket:
    """Bind and listen on ``host:port`` now, with a clear error when the port is taken."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        return socket.create_server((host, port), family=family, backlog=64)
    except OSError as exc:
        if exc.errno in (98, 48, 10048):  # EADDRINUSE on Linux / macOS / Windows
            raise ServeError(f"port {port} on {host} is already in use (is another `woundview serve` running?); "
                             f"choose another {what}") from None
        raise ServeError(f"cannot listen on {host}:{port} ({exc.strerror or exc})") from None


@dataclass
class _Pending:
    gate: AccessGate
    sock: socket.socket
    ssl_context: ssl.SSLContext | None
    static_root: Path | None
    title: str
    used: bool = False
    loop: asyncio.AbstractEventLoop | None = None
    index_cache: dict = field(default_factory=dict)


_BUILD_LOCK = threading.Lock()
_pending: _Pending | None = None

_SECURITY_HEADERS = {
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
}
_MIME = {".css": "text/css; charset=utf-8", ".html": "text/html; charset=utf-8", ".svg": "image/svg+xml",
         ".png": "image/png", ".js": "application/javascript", ".txt": "text/plain; charset=utf-8"}


def _response(status: int, reason: str, headers: dict[str, str], body: bytes):
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    h = Headers()
    for k, v in {**_SECURITY_HEADERS, "Content-Type": "text/html; charset=utf-8", **headers}.items():
        h[k] = v
    h["Content-Length"] = str(len(body))
    return Response(status, reason, h, body)


def _own_file(root: Path, rel: str) -> Path | None:
    segments = [s for s in rel.split("/") if s and s != "."]
    if not segments or any(s == ".." or "\\" in s for s in segments):
        return None
    p = root.joinpath(*segments)
    return p if p.is_file() else None


def _index_html(p: _Pending, viser_root: Path) -> bytes:
    """viser's page with our stylesheet and title."""
    if "raw" not in p.index_cache:
        page = (viser_root / "index.html").read_text()
        page = page.replace("<title>Viser</title>", f"<title>{p.title}</title>", 1)
        page = page.replace("</head>", '<link rel="stylesheet" href="/woundview/style.css"></head>', 1)
        p.index_cache["raw"] = page.encode()
        p.index_cache["gz"] = gzip.compress(p.index_cache["raw"])
    return p.index_cache["raw"]


def _make_process_request(p: _Pending, viser_pr):
    from urllib.parse import unquote, urlsplit

    viser_root = Path(__import__("viser").__file__).resolve().parent / "client" / "build"

    def process_request(connection, request):
        remote = str((connection.remote_address or ("?",))[0])
        d = p.gate.decide("GET", request.path, request.headers, remote)
        if not d.allowed:
            return _response(d.status, d.reason, d.headers, d.body)
        if request.headers.get("Upgrade", "").lower() == "websocket":
            connection._woundview_session = d.session  # read by the handler wrapper below
            return None
        path = unquote(urlsplit(request.path).path)
        if path in ("/", "/index.html"):
            raw = _index_html(p, viser_root)
            if "gzip" in request.headers.get("Accept-Encoding", ""):
                return _response(200, "OK", {"Content-Encoding": "gzip", "Cache-Control": "no-store"},
                                 p.index_cache["gz"])
            return _response(200, "OK", {"Cache-Control": "no-store"}, raw)
        if path.startswith("/woundview/") and p.static_root is not None:
            f = _own_file(p.static_root, path[len("/woundview/"):])
            if f is None:
                return _response(404, "Not Found", {}, b"not found")
            return _response(200, "OK", {"Content-Type": _MIME.get(f.suffix.lower(), "application/octet-stream"),
                                         "Cache-Control": "no-cache"}, f.read_bytes())
        r = viser_pr(connection, request) if viser_pr is not None else None
        if r is not None:
            for k, v in _SECURITY_HEADERS.items():
                r.headers[k] = v
        return r

    return process_request


def _make_handler(p: _Pending, viser_handler):
    gate = p.gate

    async def handler(connection) -> None:
        session = getattr(connection, "_woundview_session", None)
        if session is None:  # cannot happen: process_request let it through only with a session
            await connection.close(4401, "no session")
            return
        gate.attach(session, connection)
        orig_recv = connection.recv

        async def recv(*args, **kwargs):
            message = await orig_recv(*args, **kwargs)
            gate.touch(session)
            return message

        connection.recv = recv

        async def watchdog() -> None:
            while True:
                await asyncio.sleep(WATCHDOG_PERIOD_S)
                if gate.session_expired(session):
                    log.info("%s session %s ended; closing its connection", gate.role, session.label)
                    await connection.close(4401, "session ended")
                    return

        dog = asyncio.create_task(watchdog())
        try:
            await viser_handler(connection)
        finally:
            dog.cancel()
            gate.detach(session, connection)

    return handler


def _serve(handler, host=None, port=None, **kwargs):
    """Stands in for ``websockets.asyncio.server.serve`` inside viser.infra._infra."""
    global _pending
    import websockets.asyncio.server as ws_server

    p = _pending
    if p is None:  # a viser server not built by start_gated_server: untouched
        return ws_server.serve(handler, host, port, **kwargs)
    if p.used:
        # viser retries the next port after an OSError: never let a retry bind anything.
        raise RuntimeError("woundview: refusing a second bind attempt for a gated server")
    p.used = True
    p.loop = asyncio.get_event_loop()
    kwargs["process_request"] = _make_process_request(p, kwargs.get("process_request"))
    kwargs["max_size"] = MAX_INCOMING_BYTES
    kwargs["ssl"] = p.ssl_context
    return ws_server.serve(_make_handler(p, handler), sock=p.sock, **kwargs)


class _Shim(SimpleNamespace):
    """``websockets`` as viser.infra._infra sees it: the real module but for ``asyncio.server.serve``."""

    def __init__(self, real, override: dict[str, Any]):
        super().__init__()
        object.__setattr__(self, "_real", real)
        object.__setattr__(self, "_override", override)

    def __getattr__(self, name):
        if name in self._override:
            return self._override[name]
        return getattr(self._real, name)


def _install_hook() -> None:
    import viser.infra._infra as infra
    import websockets
    import websockets.asyncio
    import websockets.asyncio.server

    if isinstance(infra.websockets, _Shim):
        return
    server_shim = _Shim(websockets.asyncio.server, {"serve": _serve})
    asyncio_shim = _Shim(websockets.asyncio, {"server": server_shim})
    infra.websockets = _Shim(websockets, {"asyncio": asyncio_shim})


@dataclass
class GatedServer:
    server: Any  # viser.ViserServer
    gate: AccessGate
    host: str
    port: int
    scheme: str
    _pending: _Pending

    @property
    def url(self) -> str:
        return f"{self.scheme}://{_url_host(self.host)}:{self.port}"

    def close_all_connections(self) -> None:
        """Close every websocket now (after revoking sessions, so they cannot reconnect)."""
        self.server._websock_server.disconnect_all_clients()

    def stop(self) -> None:
        self.server.stop()


def _url_host(host: str) -> str:
    if host in ("0.0.0.0", "::", ""):
        return lan_address()
    return f"[{host}]" if ":" in host else host


def lan_address() -> str:
    """The address other devices on the LAN reach this machine at (no packet is sent)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("10.255.255.255", 1))
        return s.getsockname()[0]
    except OSError:
        return socket.gethostname()
    finally:
        s.close()


def start_gated_server(gate: AccessGate, *, host: str, port: int, ssl_context: ssl.SSLContext | None,
                       static_root: Path | None, title: str = "woundview", what: str = "--port") -> GatedServer:
    """Start a viser server behind ``gate`` on ``host:port`` (0 = any free port)."""
    import viser
    import viser._messages as messages

    global _pending
    check_versions()
    _install_hook()
    sock = bind_socket(host, port, what)
    with _BUILD_LOCK:
        p = _Pending(gate, sock, ssl_context, static_root, title)
        _pending = p
        try:
            # viser prints a banner with rich on stdout; stdout is reserved for the links.
            with contextlib.redirect_stdout(sys.stderr):
                server = viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            _pending = None
    if not p.used:
        server.stop()
        sock.close()
        raise ServeError(f"viser {viser.__version__} did not start its server through the access gate's hook; "
                         "refusing to serve ungated")
    bound = sock.getsockname()[1]
    server._websock_server._port = bound
    # No public tunnels: the share-URL handlers open one for any client that asks.
    for cls in (messages.ShareUrlRequest, messages.ShareUrlDisconnect):
        with contextlib.suppress(AssertionError, KeyError):
            server._websock_server.unregister_handler(cls)
    server.request_share_url = _no_share  # belt and braces: nothing left to call it
    scheme = "https" if ssl_context is not None else "http"
    gs = GatedServer(server, gate, host, bound, scheme, p)
    gate.base_url = gs.url
    return gs


def _no_share(*_args, **_kwargs):
    log.warning("a share URL was requested and refused (public tunnels are disabled)")
    return None


def client_address(server: Any, client_id: int) -> str:
    """The address a viser client connected from (for the audit log), or ``"unknown"``.

    viser's ``ClientHandle`` does not expose it; its websocket server keeps the
    connection per client id (viser is pinned, see :func:`check_versions`).
    """
    try:
        conn = server._websock_server._live_connections.get(client_id)
        addr = conn.remote_address if conn is not None else None
        return str(addr[0]) if addr else "unknown"
    except AttributeError:
        return "unknown"
