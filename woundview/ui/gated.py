"""A viser server whose every request and websocket passes the access gate first.

Longer than the ~600 lines the other modules keep to, as one piece: the hook into viser's ``serve``, the gate on
each request and the session-bound websocket are one security boundary, pinned to one viser version and tested
together (tests/test_security_gate.py).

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
import struct
import sys
import threading
import time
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
#: messages per second a connection may send (a dragged camera sends about 60), and the burst; beyond, its
#: messages are read more slowly (only its own: each connection has its own reader)
MESSAGE_RATE_HZ = 120.0
MESSAGE_BURST = 240
#: GUI changes (presses, typed values) per second per client and their burst; beyond, they are dropped
GUI_RATE_HZ = 20.0
GUI_BURST = 40
#: uploads: only to an upload button, at most this size and this many parts, one at a time per client
MAX_UPLOAD_BYTES = 16 << 20
MAX_UPLOAD_PARTS = 256
#: the longest text a client may type into a text input
MAX_TEXT_CHARS = 200
#: request headers that must appear at most once (a second Host, Cookie or Origin is ambiguous: 400)
SINGLE_HEADERS = ("Host", "Cookie", "Origin", "Upgrade", "Sec-WebSocket-Key")


class ServeError(WoundviewError):
    """The app server cannot start as asked (busy port, wrong library version, TLS files)."""


def check_versions() -> None:
    import viser
    import websockets

    found = {"viser": viser.__version__, "websockets": websockets.__version__}
    if found != PINNED:
        raise ServeError(
            f"the access gate is written for viser {PINNED['viser']} and websockets "
            f"{PINNED['websockets']}, found viser {found['viser']} and websockets "
            f"{found['websockets']}; refusing to serve without it (reinstall the pinned versions)"
        )


class _Bucket:
    """A token bucket: ``take()`` → seconds to wait before the next message is due (0: now)."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = rate, burst
        self.tokens = burst
        self.t = time.monotonic()

    def take(self) -> float:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        self.tokens -= 1.0
        return 0.0 if self.tokens >= 0 else -self.tokens / self.rate

    def allow(self) -> bool:
        """Take a token if there is one (a refused message costs none: the rate recovers)."""
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class PendingLimits:
    """Connections accepted but not yet let through the gate, per address: capped before anything is parsed.

    A slow client that opens sockets and sends nothing holds a file descriptor each until ``open_timeout``;
    beyond ``per_address`` such sockets from one address (or ``total`` in all) a new one is closed at accept."""

    def __init__(self, per_address: int, total: int) -> None:
        self.per_address, self.total = per_address, total
        self._lock = threading.Lock()
        self._by_fd: dict[int, str] = {}
        self._count: dict[str, int] = {}
        self.refused = 0

    def admit(self, fd: int, addr: str) -> bool:
        with self._lock:
            if self._count.get(addr, 0) >= self.per_address or len(self._by_fd) >= self.total:
                self.refused += 1
                return False
            self._by_fd[fd] = addr
            self._count[addr] = self._count.get(addr, 0) + 1
            return True

    def done(self, fd: int) -> None:
        """The connection was let through the gate, or closed: it is pending no more."""
        with self._lock:
            addr = self._by_fd.pop(fd, None)
            if addr is not None:
                n = self._count.get(addr, 1) - 1
                if n <= 0:
                    self._count.pop(addr, None)
                else:
                    self._count[addr] = n

    def pending(self, addr: str | None = None) -> int:
        with self._lock:
            return len(self._by_fd) if addr is None else self._count.get(addr, 0)


class _CountedSocket(socket.socket):
    """An accepted connection that leaves :class:`PendingLimits` when it is closed."""

    _limits: PendingLimits | None = None

    def close(self) -> None:
        lim, self._limits = self._limits, None
        if lim is not None:
            with contextlib.suppress(OSError):
                lim.done(self.fileno())
        super().close()


class _GuardedListener(socket.socket):
    """The listening socket: ``accept`` (called by asyncio) closes a connection over the pending limits at once."""

    limits: PendingLimits

    def accept(self):
        for _ in range(32):  # then give the event loop a turn: a storm of refused connects must not hold it
            fd, addr = self._accept()
            conn = _CountedSocket(self.family, self.type, self.proto, fileno=fd)
            host = str(addr[0]) if addr else "?"
            if self.limits.admit(fd, host):
                conn._limits = self.limits
                if socket.getdefaulttimeout() is None and self.gettimeout():
                    conn.setblocking(True)
                return conn, addr
            with contextlib.suppress(OSError):
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # RST, no TIME_WAIT
            conn.close()
            log.debug("connection from %s closed at accept: too many pending connections", host)
        raise BlockingIOError("woundview: refused connections; accepting again on the next turn")


def bind_socket(host: str, port: int, what: str, limits: PendingLimits | None = None) -> socket.socket:
    """Bind and listen on ``host:port`` now, with a clear error when the port is taken."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        sock = socket.create_server((host, port), family=family, backlog=128)
        if limits is None:
            return sock
        guarded = _GuardedListener(sock.family, sock.type, sock.proto, fileno=sock.detach())
        guarded.limits = limits
        return guarded
    except OSError as exc:
        if exc.errno in (98, 48, 10048):  # EADDRINUSE on Linux / macOS / Windows
            raise ServeError(
                f"port {port} on {host} is already in use (is another `woundview serve` running?); "
                f"choose another {what}"
            ) from None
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
    limits: PendingLimits | None = None
    #: messages whose reading was delayed by a connection's rate cap, and GUI changes dropped (for tests, logs)
    throttled: int = 0


_BUILD_LOCK = threading.Lock()
_pending: _Pending | None = None

_SECURITY_HEADERS = {
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
}
_MIME = {
    ".css": "text/css; charset=utf-8",
    ".html": "text/html; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
    ".js": "application/javascript",
    ".txt": "text/plain; charset=utf-8",
}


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
        for name in SINGLE_HEADERS:
            if len(request.headers.get_all(name)) > 1:
                log.warning(
                    "%s: request from %s with %d %s headers refused",
                    p.gate.role,
                    remote,
                    len(request.headers.get_all(name)),
                    name,
                )
                return _response(400, "Bad Request", {}, b"bad request: repeated " + name.encode() + b" header")
        d = p.gate.decide("GET", request.path, request.headers, remote)
        if not d.allowed:
            return _response(d.status, d.reason, d.headers, d.body)
        if request.headers.get("Upgrade", "").lower() == "websocket":
            connection._woundview_session = d.session  # read by the handler wrapper below
            if p.limits is not None:  # through the gate: no longer a pending connection
                with contextlib.suppress(Exception):
                    p.limits.done(connection.transport.get_extra_info("socket").fileno())
            return None
        path = unquote(urlsplit(request.path).path)
        if path in ("/", "/index.html"):
            raw = _index_html(p, viser_root)
            if "gzip" in request.headers.get("Accept-Encoding", ""):
                return _response(
                    200, "OK", {"Content-Encoding": "gzip", "Cache-Control": "no-store"}, p.index_cache["gz"]
                )
            return _response(200, "OK", {"Cache-Control": "no-store"}, raw)
        if path.startswith("/woundview/") and p.static_root is not None:
            f = _own_file(p.static_root, path[len("/woundview/") :])
            if f is None:
                return _response(404, "Not Found", {}, b"not found")
            return _response(
                200,
                "OK",
                {"Content-Type": _MIME.get(f.suffix.lower(), "application/octet-stream"), "Cache-Control": "no-cache"},
                f.read_bytes(),
            )
        r = viser_pr(connection, request) if viser_pr is not None else None
        if r is not None:
            for k, v in _SECURITY_HEADERS.items():
                r.headers[k] = v
        return r

    return process_request


def _make_handler(p: _Pending, viser_handler):
    import websockets.exceptions

    gate = p.gate

    async def handler(connection) -> None:
        session = getattr(connection, "_woundview_session", None)
        if session is None:  # cannot happen: process_request let it through only with a session
            await connection.close(4401, "no session")
            return
        gate.attach(session, connection)
        orig_recv = connection.recv
        bucket = _Bucket(MESSAGE_RATE_HZ, MESSAGE_BURST)

        async def recv(*args, **kwargs):
            message = await orig_recv(*args, **kwargs)
            if gate.session_expired(session):  # idle or revoked: nothing more from it reaches viser
                await connection.close(4401, "session ended")
                raise websockets.exceptions.ConnectionClosedOK(None, None)
            gate.touch(session)
            wait = bucket.take()
            if wait > 0:  # this connection alone is read more slowly
                p.throttled += 1
                await asyncio.sleep(wait)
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
    kwargs["open_timeout"] = p.gate.config.open_timeout_s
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


# -- what a client may send ------------------------------------------------------------------------------
def _inactive(st: Any) -> bool:
    """A control shown disabled or hidden (the client's browser would not send a press or a value)."""
    props = st.props
    return bool(getattr(props, "disabled", False)) or not getattr(props, "visible", True) or st.removed


def _allowed_value(handle: Any, value: Any) -> bool:
    """Whether ``value`` is one the control could have sent itself (an option it offers, a number in its
    range, a short text)."""
    st = handle._impl
    props = st.props
    options = getattr(props, "options", None)
    if options is not None and not st.is_button:
        return value in tuple(options)
    if options is not None:  # a button group: its value is the pressed option
        return value in tuple(options)
    if isinstance(st.value, str):
        return isinstance(value, str) and len(value) <= MAX_TEXT_CHARS
    if isinstance(st.value, bool):
        return isinstance(value, bool)
    lo, hi = getattr(props, "min", None), getattr(props, "max", None)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (lo is None or value >= lo) and (hi is None or value <= hi)
    return not isinstance(value, (dict, list)) or isinstance(st.value, tuple)


def _guard_gui_api() -> None:
    """Patch viser's GuiApi (every server's and every client's): what a client sends is checked first.

    viser copies *any* field of a ``GuiUpdateMessage`` onto the server-side handle — ``update_cb=[]``
    removed a button's callbacks for everyone, ``disabled=False`` pressed a disabled one (issue 13).  Here
    only ``value`` is taken, only for a control that is visible and enabled, only a value the control could
    send, at most ``GUI_RATE_HZ`` a second per client; an upload only to an upload button, within caps."""
    from viser import _gui_api, _messages

    api = _gui_api.GuiApi
    if getattr(api, "_woundview_guarded", False):
        return
    orig_update = api._handle_gui_updates
    orig_hold = api._handle_gui_button_hold
    orig_start = api._handle_file_transfer_start
    orig_part = api._handle_file_transfer_part

    def _rate_ok(self, client_id) -> bool:
        buckets = self.__dict__.setdefault("_woundview_buckets", {})
        b = buckets.get(client_id)
        if b is None:
            if len(buckets) > 1024:
                buckets.clear()
            b = buckets[client_id] = _Bucket(GUI_RATE_HZ, GUI_BURST)
        return b.allow()

    async def _handle_gui_updates(self, client_id, message):
        handle = self._gui_input_handle_from_uuid.get(message.uuid, None)
        if handle is None or handle._impl.removed:
            return
        st = handle._impl
        label = getattr(st.props, "label", "")
        extra = sorted(k for k in message.updates if k != "value")
        if extra:
            log.warning(
                "client %s sent fields %s for GUI element %r: ignored (only values are taken)", client_id, extra, label
            )
        if "value" not in message.updates:
            return
        if _inactive(st):
            log.info("client %s changed the disabled or hidden GUI element %r: ignored", client_id, label)
            return
        value = message.updates["value"]
        try:
            ok = _allowed_value(handle, value)
        except Exception:
            ok = False
        if not ok:
            log.warning("client %s sent a value the GUI element %r cannot have: ignored", client_id, label)
            return
        if not _rate_ok(self, client_id):
            log.debug("client %s: GUI changes over %.0f/s dropped", client_id, GUI_RATE_HZ)
            return
        await orig_update(self, client_id, _messages.GuiUpdateMessage(uuid=message.uuid, updates={"value": value}))

    async def _handle_gui_button_hold(self, client_id, message):
        handle = self._gui_input_handle_from_uuid.get(message.uuid, None)
        if handle is None or _inactive(handle._impl) or not _rate_ok(self, client_id):
            return
        r = orig_hold(self, client_id, message)
        if asyncio.iscoroutine(r):
            await r

    def _handle_file_transfer_start(self, client_id, message):
        from viser._gui_handles import GuiUploadButtonHandle

        handle = self._gui_input_handle_from_uuid.get(message.source_component_uuid, None)
        mine = [t for t, st in self._current_file_upload_states.items() if st["client_id"] == client_id]
        why = None
        if not isinstance(handle, GuiUploadButtonHandle):
            why = "not an upload button"
        elif _inactive(handle._impl):
            why = "a disabled or hidden upload button"
        elif not (0 <= int(message.size_bytes) <= MAX_UPLOAD_BYTES):
            why = f"{message.size_bytes} bytes (at most {MAX_UPLOAD_BYTES})"
        elif not (0 <= int(message.part_count) <= MAX_UPLOAD_PARTS):
            why = f"{message.part_count} parts (at most {MAX_UPLOAD_PARTS})"
        elif mine:
            why = "another upload of this client is in progress"
        if why is not None:
            log.warning("client %s: upload refused (%s)", client_id, why)
            return
        return orig_start(self, client_id, message)

    def _handle_file_transfer_part(self, client_id, message):
        st = self._current_file_upload_states.get(message.transfer_uuid)
        if st is None or st["client_id"] != client_id:
            return
        if st["transferred_bytes"] + len(message.content) > st["total_bytes"]:
            self._current_file_upload_states.pop(message.transfer_uuid, None)  # lies about its size: dropped
            log.warning("client %s: upload larger than it declared; dropped", client_id)
            return
        return orig_part(self, client_id, message)

    api._handle_gui_updates = _handle_gui_updates
    api._handle_gui_button_hold = _handle_gui_button_hold
    api._handle_file_transfer_start = _handle_file_transfer_start
    api._handle_file_transfer_part = _handle_file_transfer_part
    api._woundview_guarded = True


class _RememberedAddresses(dict):
    """viser's ``_live_connections`` (client id → connection) that also remembers each client's address
    after it left, so a late audit row (a sign-in checked after the client closed) still says where from."""

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.addresses: dict[int, str] = {}

    def __setitem__(self, client_id, connection) -> None:
        super().__setitem__(client_id, connection)
        with contextlib.suppress(Exception):
            if len(self.addresses) > 4096:
                for k in list(self.addresses)[:2048]:
                    del self.addresses[k]
            self.addresses[client_id] = str(connection.remote_address[0])


def _install_hook() -> None:
    import viser.infra._infra as infra
    import websockets
    import websockets.asyncio
    import websockets.asyncio.server

    _guard_gui_api()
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


def start_gated_server(
    gate: AccessGate,
    *,
    host: str,
    port: int,
    ssl_context: ssl.SSLContext | None,
    static_root: Path | None,
    title: str = "woundview",
    what: str = "--port",
) -> GatedServer:
    """Start a viser server behind ``gate`` on ``host:port`` (0 = any free port)."""
    import viser
    import viser._messages as messages

    global _pending
    from .. import logredact

    logredact.install()
    if _QUIET not in logging.getLogger("websockets.server").filters:
        logging.getLogger("websockets.server").addFilter(_QUIET)
    check_versions()
    _install_hook()
    soft = _raise_open_file_limit()
    # pending connections may use at most a quarter of the descriptors (two servers, the store, the rest)
    limits = PendingLimits(
        gate.config.max_pending_per_address,
        max(16, min(gate.config.max_pending, soft // 4)) if soft else gate.config.max_pending,
    )
    sock = bind_socket(host, port, what, limits)
    with _BUILD_LOCK:
        p = _Pending(gate, sock, ssl_context, static_root, title, limits=limits)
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
        raise ServeError(
            f"viser {viser.__version__} did not start its server through the access gate's hook; "
            "refusing to serve ungated"
        )
    bound = sock.getsockname()[1]
    server._websock_server._port = bound
    # No public tunnels: the share-URL handlers open one for any client that asks.
    for cls in (messages.ShareUrlRequest, messages.ShareUrlDisconnect):
        with contextlib.suppress(AssertionError, KeyError):
            server._websock_server.unregister_handler(cls)
    server.request_share_url = _no_share  # belt and braces: nothing left to call it
    ws = server._websock_server
    ws._live_connections = _RememberedAddresses(ws._live_connections)
    scheme = "https" if ssl_context is not None else "http"
    gs = GatedServer(server, gate, host, bound, scheme, p)
    gate.base_url = gs.url
    return gs


class _QuietHandshakeFailures(logging.Filter):
    """websockets logs every handshake a client never finished ("opening handshake failed", with a traceback)
    at ERROR: an idle-socket flood would fill the log.  They are counted and logged once a minute instead."""

    def __init__(self) -> None:
        super().__init__()
        self.dropped = 0
        self._last = 0.0

    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage() != "opening handshake failed":
            return True
        self.dropped += 1
        now = time.monotonic()
        if now - self._last >= 60.0:
            self._last = now
            log.warning(
                "%d websocket/HTTP handshake(s) not completed by their client (timed out or closed)", self.dropped
            )
        return False


_QUIET = _QuietHandshakeFailures()


def _raise_open_file_limit() -> int | None:
    """Soft open-file limit up to the hard one (each connection is a descriptor; issue 13: 256 ran out);
    → the soft limit now (None: unlimited or unknown)."""
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        want = hard if hard != resource.RLIM_INFINITY else max(soft, 65536)
        if soft != resource.RLIM_INFINITY and soft < want:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
            soft = want
        return None if soft == resource.RLIM_INFINITY else int(soft)
    except (ImportError, ValueError, OSError):  # Windows, or not allowed: the pending caps still hold
        return None


def _no_share(*_args, **_kwargs):
    log.warning("a share URL was requested and refused (public tunnels are disabled)")
    return None


def client_address(server: Any, client_id: int) -> str:
    """The address a viser client connected from (for the audit log), or ``"unknown"``.

    viser's ``ClientHandle`` does not expose it; its websocket server keeps the
    connection per client id (viser is pinned, see :func:`check_versions`).
    """
    try:
        live = server._websock_server._live_connections
        conn = live.get(client_id)
        addr = conn.remote_address if conn is not None else None
        if addr:
            return str(addr[0])
        return getattr(live, "addresses", {}).get(client_id, "unknown")
    except (AttributeError, TypeError, IndexError):
        return "unknown"
