"""The access gate against raw HTTP and websocket clients (security.md P1–P5).

These tests fail the build if an upgrade of viser or websockets lets an
unauthenticated request or websocket through: the gate depends on their
internals (woundview.ui.gated).
"""

from __future__ import annotations

import http.client
import socket
import ssl
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from _ui_standins import SyntheticSource, standin_load, standin_measure, standin_remeasure, standin_view

from woundview.ui.access import AccessConfig, AccessGate
from woundview.ui.gated import ServeError, start_gated_server
from woundview.ui.pipeline import Pipeline
from woundview.ui.server import AppOptions, start_app

VISER_PROTO = None


def _subprotocol() -> list[str]:
    import viser

    return [f"viser-v{viser.__version__}"]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    opts = AppOptions(
        port=0, data=tmp_path_factory.mktemp("serve-data"), access=AccessConfig(max_sessions=50, max_connections=50)
    )
    pipeline = Pipeline(
        standin_measure,
        standin_view,
        standin_remeasure,
        standin_load,
        segment=lambda rgb: (rgb[..., 0] > 150) & (rgb[..., 1] < 90),
        about={"model": "stand-in", "licence": "CC BY-NC 4.0", "training_data": "none"},
    )
    a = start_app(opts, pipeline, source=SyntheticSource(frames=12))
    yield a
    a.stop()


def get(port: int, path: str, headers: dict | None = None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    c.request("GET", path, headers=headers or {})
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, {k.lower(): v for k, v in r.getheaders()}, body


def redeem(gate: AccessGate, port: int) -> str:
    code = gate.issue_link().split("k=", 1)[1]
    status, headers, _ = get(port, f"/?k={code}")
    assert status == 302
    return headers["set-cookie"].split(";", 1)[0]


def ws_connect(port: int, headers: dict):
    from websockets.sync.client import connect

    return connect(f"ws://127.0.0.1:{port}", additional_headers=headers, subprotocols=_subprotocol(), open_timeout=5)


def ws_status(port: int, headers: dict) -> int:
    from websockets.exceptions import InvalidStatus

    try:
        ws = ws_connect(port, headers)
    except InvalidStatus as exc:
        return exc.response.status_code
    ws.close()
    return 101


def send(ws, message) -> None:
    ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))


# -- P1: nothing reachable off-host unless asked ----------------------------------------------------
def test_default_bind_is_loopback(app):
    from woundview.cli.serve import serve

    assert AppOptions().host == "127.0.0.1"
    assert next(p for p in serve.params if p.name == "host").default == "127.0.0.1"
    for gs in (app.operator, app.viewer):
        assert gs._pending.sock.getsockname()[0] == "127.0.0.1"


def test_busy_port_is_an_error_not_a_move():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        with pytest.raises(ServeError, match=f"port {port} .*already in use"):
            start_gated_server(
                AccessGate("operator", secure_transport=False),
                host="127.0.0.1",
                port=port,
                ssl_context=None,
                static_root=None,
            )
    finally:
        s.close()


# -- P2: every request and websocket needs a valid session -------------------------------------------
@pytest.mark.parametrize(
    "path",
    [
        "/",
        "/index.html",
        "/woundview/style.css",
        "/../../../../etc/passwd",
        "/%2e%2e/%2e%2e/etc/passwd",
        "/assets/index.js",
        "/?k=",
        "/?k=guess",
    ],
)
def test_no_cookie_is_401(app, path):
    for gs in (app.operator, app.viewer):
        status, _, body = get(gs.port, path)
        assert status == 401, (gs.gate.role, path)
        assert b'<div id="root">' not in body


def test_link_gives_a_strict_cookie_once(app):
    gate, port = app.operator.gate, app.operator.port
    code = gate.issue_link().split("k=", 1)[1]
    status, headers, _ = get(port, f"/?k={code}")
    assert status == 302 and headers["location"] == "/"
    cookie = headers["set-cookie"]
    for attr in ("HttpOnly", "Secure", "SameSite=Strict", "Path=/"):
        assert attr in cookie
    assert get(port, f"/?k={code}")[0] == 401  # single use
    status, _, body = get(port, "/", {"Cookie": cookie.split(";")[0]})
    assert status == 200
    assert b'<link rel="stylesheet" href="/woundview/style.css">' in body
    assert get(port, "/woundview/style.css", {"Cookie": cookie.split(";")[0]})[0] == 200
    assert get(port, "/woundview/../static/style.css", {"Cookie": cookie.split(";")[0]})[0] == 404


def test_expired_code_is_refused(app):
    gate, port = app.operator.gate, app.operator.port
    code = gate.issue_code(ttl_s=0.05)
    time.sleep(0.1)
    assert get(port, f"/?k={code}")[0] == 401


def test_forged_cookie_is_401(app):
    assert get(app.operator.port, "/", {"Cookie": "woundview_operator=forged"})[0] == 401


def test_roles_do_not_share_sessions(app):
    viewer_cookie = redeem(app.viewer.gate, app.viewer.port)
    operator_cookie = redeem(app.operator.gate, app.operator.port)
    assert get(app.operator.port, "/", {"Cookie": viewer_cookie})[0] == 401
    assert get(app.viewer.port, "/", {"Cookie": operator_cookie})[0] == 401
    # an operator link does not open the viewer's server either
    code = app.operator.gate.issue_code()
    assert get(app.viewer.port, f"/?k={code}")[0] == 401


def test_websocket_handshake_matrix(app):
    port = app.operator.port
    cookie = redeem(app.operator.gate, port)
    own = f"http://127.0.0.1:{port}"
    assert ws_status(port, {"Origin": own}) == 401  # no cookie
    assert ws_status(port, {"Origin": own, "Cookie": "woundview_operator=nope"}) == 401
    assert ws_status(port, {"Cookie": cookie, "Origin": "http://evil.example"}) == 403
    assert ws_status(port, {"Cookie": cookie, "Origin": f"http://127.0.0.1:{port + 7}"}) == 403
    assert ws_status(port, {"Cookie": cookie}) == 403  # no Origin at all
    ws = ws_connect(port, {"Cookie": cookie, "Origin": own})
    try:
        assert len(ws.recv(timeout=5)) > 0  # the scene streams only after the gate
    finally:
        ws.close()


def test_repeated_bad_codes_lock_the_address_out():
    gate = AccessGate("viewer", secure_transport=False, config=AccessConfig(max_failures=3, lockout_s=60))
    gate.base_url = "http://127.0.0.1:1"
    for _ in range(3):
        assert gate.decide("GET", "/?k=bad", {}, "10.0.0.9").status == 401
    good = gate.issue_code()
    assert gate.decide("GET", f"/?k={good}", {}, "10.0.0.9").status == 429
    assert gate.decide("GET", f"/?k={good}", {}, "10.0.0.8").status == 302


def test_idle_and_max_age_expiry_and_session_cap():
    now = [0.0]
    cfg = AccessConfig(idle_s=100, max_age_s=1000, max_sessions=2)
    gate = AccessGate("operator", secure_transport=False, config=cfg, clock=lambda: now[0])

    def login() -> dict:
        d = gate.decide("GET", f"/?k={gate.issue_code()}", {}, "1.2.3.4")
        return {"Cookie": d.headers["Set-Cookie"].split(";")[0]} if d.status == 302 else {"status": d.status}

    a, b = login(), login()
    assert login() == {"status": 503}  # cap
    now[0] = 90
    assert gate.decide("GET", "/", a, "1.2.3.4").allowed  # refreshes a
    now[0] = 150
    assert gate.decide("GET", "/", a, "1.2.3.4").allowed
    assert gate.decide("GET", "/", b, "1.2.3.4").status == 401  # b idle for 150 s
    now[0] = 1001
    assert gate.decide("GET", "/", a, "1.2.3.4").status == 401  # too old, however active


def test_reverse_proxy_origin_setting():
    gate = AccessGate(
        "operator", secure_transport=True, config=AccessConfig(allowed_origins=("https://wounds.example",))
    )
    d = gate.decide("GET", f"/?k={gate.issue_code()}", {}, "1.1.1.1")
    cookie = d.headers["Set-Cookie"].split(";")[0]
    ws = {"Upgrade": "websocket", "Cookie": cookie, "Host": "10.0.0.5:8080"}
    assert gate.decide("GET", "/", {**ws, "Origin": "https://wounds.example"}, "1.1.1.1").allowed
    assert gate.decide("GET", "/", {**ws, "Origin": "https://10.0.0.5:8080"}, "1.1.1.1").allowed
    assert gate.decide("GET", "/", {**ws, "Origin": "http://10.0.0.5:8080"}, "1.1.1.1").status == 403


def test_revoked_viewer_is_disconnected(app):
    port = app.viewer.port
    cookie = redeem(app.viewer.gate, port)
    ws = ws_connect(port, {"Cookie": cookie, "Origin": f"http://127.0.0.1:{port}"})
    ws.recv(timeout=5)
    app.revoke_viewers()
    from websockets.exceptions import ConnectionClosed

    with pytest.raises(ConnectionClosed):
        for _ in range(1000):
            ws.recv(timeout=5)
    assert get(port, "/", {"Cookie": cookie})[0] == 401


# -- P3: a viewer cannot change data ------------------------------------------------------------------
def test_viewer_cannot_capture_even_with_forged_messages(app):
    import viser._messages as m

    c = app.controller
    op_view, vw_view = app.views
    viewer_server = app.viewer.server
    # Structural: nothing on the viewer's server reacts to input.
    for handle in viewer_server.gui._gui_input_handle_from_uuid.values():
        assert not handle._impl.update_cb, f"viewer GUI element {handle.label!r} has a callback"
    port = app.viewer.port
    cookie = redeem(app.viewer.gate, port)
    ws = ws_connect(port, {"Cookie": cookie, "Origin": f"http://127.0.0.1:{port}"})
    try:
        ws.recv(timeout=5)
        targets = [
            op_view.btn_capture._impl.uuid,
            op_view.btn_finish._impl.uuid,
            op_view.btn_save._impl.uuid,
            op_view.btn_viewer_link._impl.uuid,
        ] + list(viewer_server.gui._gui_input_handle_from_uuid)
        for uuid in targets:
            send(ws, m.GuiUpdateMessage(uuid=uuid, updates={"value": True}))
        send(
            ws,
            m.SceneNodeClickMessage(
                name="/world/result/mesh",
                instance_index=None,
                ray_origin=(0, 0, 0),
                ray_direction=(0, 1, 0),
                screen_pos=(0.5, 0.5),
                modifier=None,
            ),
        )
        time.sleep(1.0)
    finally:
        ws.close()
    assert c.stage == "live" and not c.versions and c.capture is None
    assert not (Path(c.data_dir) / "sessions").exists()


# -- P4: no public tunnel -----------------------------------------------------------------------------
def test_share_url_request_opens_nothing(app, monkeypatch):
    import viser._messages as m
    import viser._tunnel as tunnel

    opened = []
    monkeypatch.setattr(tunnel.ViserTunnel, "__init__", lambda self, *a, **k: opened.append(a))
    for gs in (app.operator, app.viewer):
        handlers = gs.server._websock_server._incoming_handlers
        assert m.ShareUrlRequest not in handlers and m.ShareUrlDisconnect not in handlers
        cookie = redeem(gs.gate, gs.port)
        ws = ws_connect(gs.port, {"Cookie": cookie, "Origin": f"http://127.0.0.1:{gs.port}"})
        try:
            ws.recv(timeout=5)
            send(ws, m.ShareUrlRequest())
            time.sleep(0.5)
        finally:
            ws.close()
        assert gs.server._share_tunnel is None
    assert opened == []


# -- P5: encrypted in transit --------------------------------------------------------------------------
def test_tls_port_refuses_plain_http(tmp_path):
    from woundview.ui.tls import ensure_self_signed, fingerprint_sha256, server_context

    cert, key, created = ensure_self_signed(tmp_path / "tls", ["127.0.0.1", "localhost"])
    assert created and (key.stat().st_mode & 0o777) == 0o600
    assert len(fingerprint_sha256(cert).split(":")) == 32
    gate = AccessGate("operator", secure_transport=True)
    gs = start_gated_server(gate, host="127.0.0.1", port=0, ssl_context=server_context(cert, key), static_root=None)
    try:
        assert gs.url.startswith("https://")
        with pytest.raises((http.client.HTTPException, ConnectionError, OSError)):
            c = http.client.HTTPConnection("127.0.0.1", gs.port, timeout=5)
            c.request("GET", "/")
            status = c.getresponse().status
            raise AssertionError(f"plain HTTP got an answer: {status}")  # pragma: no cover
        ctx = ssl.create_default_context(cafile=str(cert))
        c = http.client.HTTPSConnection("127.0.0.1", gs.port, timeout=5, context=ctx)
        c.request("GET", "/")
        assert c.getresponse().status == 401  # TLS works, and the gate still applies
        code = gate.issue_code()
        c = http.client.HTTPSConnection("127.0.0.1", gs.port, timeout=5, context=ctx)
        c.request("GET", f"/?k={code}")
        assert c.getresponse().status == 302
    finally:
        gs.stop()


# -- the pins the gate depends on ----------------------------------------------------------------------
def test_unpinned_versions_refuse_to_serve(monkeypatch):
    import viser

    monkeypatch.setattr(viser, "__version__", "1.2.0")
    with pytest.raises(ServeError, match="refusing to serve"):
        start_gated_server(
            AccessGate("operator", secure_transport=False), host="127.0.0.1", port=0, ssl_context=None, static_root=None
        )


def test_gate_fails_closed_when_the_hook_is_not_reached(monkeypatch):
    import viser.infra._infra as infra
    import websockets

    import woundview.ui.gated as gated

    monkeypatch.setattr(infra, "websockets", websockets)  # as if viser stopped calling serve() as we expect
    monkeypatch.setattr(gated, "_install_hook", lambda: None)
    with pytest.raises(ServeError, match="ungated"):
        start_gated_server(
            AccessGate("operator", secure_transport=False), host="127.0.0.1", port=0, ssl_context=None, static_root=None
        )


def test_incoming_message_size_is_capped(app):
    port = app.operator.port
    cookie = redeem(app.operator.gate, port)
    ws = ws_connect(port, {"Cookie": cookie, "Origin": f"http://127.0.0.1:{port}"})
    from websockets.exceptions import ConnectionClosed

    ws.recv(timeout=5)
    with pytest.raises(ConnectionClosed):
        ws.send(np.zeros(2 << 20, np.uint8).tobytes())
        for _ in range(1000):
            ws.recv(timeout=5)
