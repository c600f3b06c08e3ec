"""Behind the access gate (issue 13): what a holder of the operator link, a viewer link, or another user of the
computer can do — driven against the real servers over raw websockets and HTTP on loopback, every wait bounded.

Each test names the numbered line of the issue it holds."""

from __future__ import annotations

import io
import logging
import socket
import time
from datetime import timedelta

import pytest
from _raw_client import RawClient, http_get, redeem, sign_in
from _ui_standins import (
    PATIENT,
    WOUND,
    K,
    SyntheticSource,
    saved_visit,
    standin_controller,
    standin_load,
    standin_measure,
    standin_remeasure,
    standin_view,
    synthetic_frame,
)

from woundview.ui.access import AccessConfig, AccessGate
from woundview.ui.pipeline import Pipeline
from woundview.ui.server import AppOptions, start_app


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    data = tmp_path_factory.mktemp("behind-gate")
    saved_visit(data)
    opts = AppOptions(port=0, data=data, access=AccessConfig(max_sessions=50, max_connections=50))
    pipeline = Pipeline(
        standin_measure,
        standin_view,
        standin_remeasure,
        standin_load,
        segment=lambda rgb: (rgb[..., 0] > 150) & (rgb[..., 1] < 90),
    )
    a = start_app(opts, pipeline, source=SyntheticSource(frames=12))
    yield a
    a.stop()


def operator(app, **kw) -> RawClient:
    c = RawClient(app.operator.port, redeem(app.operator.gate, app.operator.port), **kw)
    assert c.pump(10, until=lambda c: c.has("Sign in…")), "the operator panel never arrived"
    return c


def store(app):
    return app.controller.records.store


def audit(app, action: str, actor: str | None = None) -> list[dict]:
    return [r for r in store(app).audit_entries(action=action) if actor is None or r["actor"] == actor]


# -- 1. PIN guessing: per account, whatever the connection ------------------------------------------------
def test_pin_guesses_are_limited_per_account_across_connections(app):
    """Guesses for one account from four connections at once: at most 5 answered before the back-off, every
    further one refused unchecked and audited; the UI says to wait."""
    clients = [operator(app) for _ in range(4)]
    try:
        answers = []
        for rnd in range(3):
            for i, c in enumerate(clients):
                answers.append(sign_in(c, "dr.b", f"{1000 + 10 * rnd + i}"))
    finally:
        for c in clients:
            c.close()
    failed, refused = audit(app, "login_failed", "dr.b"), audit(app, "login_refused", "dr.b")
    assert len(failed) == 5, [a["action"] for a in store(app).audit_entries()][-20:]
    assert len(refused) == 12 - 5
    assert all(r["origin"] == "127.0.0.1" for r in failed + refused)  # the audit says where from
    assert "wait" in answers[-1] and "Wrong operator name or PIN" in answers[4]


def test_thirty_failures_lock_the_account_until_unlocked(app, monkeypatch):
    """29 earlier failures on record, one more wrong PIN locks ``dr.b``: the right PIN is then refused from any
    connection (said on screen, audited) until ``woundview users unlock dr.b``."""
    from click.testing import CliRunner

    from woundview.cli import main
    from woundview.records.store import Actor, _utcnow

    s = store(app)
    s.unlock_operator("dr.b")  # the previous test's failures
    for _ in range(29):
        s.log_action("login_failed", actor=Actor("dr.b", "none", "10.1.1.1"))
    monkeypatch.setattr(s, "_now", lambda: _utcnow() + timedelta(days=1))  # the back-off has run out
    with operator(app) as a, operator(app) as b:
        assert "dr.b is locked" in sign_in(a, "dr.b", "0000")  # the 30th failure, answered: now locked
        said = sign_in(b, "dr.b", "1357")  # the right PIN, another connection
        assert "locked" in said and "woundview users unlock dr.b" in said
        assert not [g for g in b.live() if str(g["props"].get("_markdown", "")).startswith("Signed in:")]
        assert len(audit(app, "account_locked", "dr.b")) == 1
        assert audit(app, "login_refused", "dr.b")[-1]["detail"]["locked"] is True
        r = CliRunner().invoke(main, ["users", "unlock", "dr.b", "--data", str(app.opts.data)])
        assert r.exit_code == 0 and "unlocked dr.b" in r.stdout, r.output
        assert "Signed in as dr.b" in sign_in(b, "dr.b", "1357")


def test_unknown_names_cost_the_same_key_derivation(app, monkeypatch):
    """An unknown name is checked against a hash like a known one (its answer takes as long), and counted."""
    from woundview.records import accounts

    calls = []
    real = accounts.verify_secret
    monkeypatch.setattr(accounts, "verify_secret", lambda secret, stored: calls.append(stored) or real(secret, stored))
    s = store(app)
    assert s.sign_in("no-such-nurse", "2468", origin="t").actor is None
    assert s.sign_in("nurse1", "9999", origin="t").actor is None
    assert len(calls) == 2 and calls[0].startswith("scrypt$15$") and calls[1].startswith("scrypt$15$")
    assert s.login_state("no-such-nurse").failures == 1


# -- 6. a sign-in flood ---------------------------------------------------------------------------------------
def test_a_sign_in_flood_is_bounded_and_others_still_act(app):
    """100 presses of "Sign in" sent at once by one connection are checked at most a few times (one at a time
    per connection), audited with their origin; another client's Capture still works meanwhile."""
    c = app.controller
    n0 = len(audit(app, "login_failed")) + len(audit(app, "login_refused"))
    with operator(app) as attacker, operator(app) as nurse:
        attacker.press("Sign in…")
        assert attacker.pump(10, until=lambda cl: cl.has("Operator name"))
        ok = attacker.uuid("Sign in")
        attacker.update(attacker.uuid("Operator name"), value="flood-name")
        keys = next(
            u for u, g in attacker.gui.items() if g["type"] == "GuiButtonGroupMessage" and "5" in g["props"]["options"]
        )
        for _ in range(50):  # a key and Sign in, 50 times: 50 guesses queued in a few milliseconds
            attacker.update(keys, value="5")
            attacker.update(ok, value=True)
        nurse.press("Capture")
        assert nurse.pump(15, until=lambda _: c.stage != "live"), "Capture did not answer during the flood"
        attacker.pump(2.0)
    rows = audit(app, "login_failed", "flood-name") + audit(app, "login_refused", "flood-name")
    assert len(rows) <= 3, len(rows)
    assert {r["origin"] for r in rows} == {"127.0.0.1"}
    assert len(audit(app, "login_failed")) + len(audit(app, "login_refused")) - n0 == len(rows)
    _back_to_live(app)


def _back_to_live(app) -> None:
    c = app.controller
    t_end = time.monotonic() + 60
    while c.busy and time.monotonic() < t_end:
        if c.stage == "capturing":
            c.finish_sweep()
        time.sleep(0.1)
    assert c.go_live().ok


# -- 2. nothing patient-related before sign-in ------------------------------------------------------------------
def test_an_operator_link_without_a_pin_sees_nothing_patient_related(app):
    gate = app.viewer.gate
    with (
        operator(app) as nurse,
        operator(app) as outsider,
        RawClient(app.viewer.port, redeem(gate, app.viewer.port)) as viewer,
    ):
        assert "Signed in as nurse1" in sign_in(nurse, "nurse1", "2468")
        assert nurse.pump(10, until=lambda cl: PATIENT in cl.texts())  # earlier results, for the signed-in
        outsider.pump(1.0)
        viewer.pump(1.0)
        for cl in (outsider, viewer):
            shown = cl.texts()
            assert PATIENT not in shown and WOUND not in shown and "nurse1" not in shown
            assert not cl.has("Earlier results") and not cl.has("Trend") and not cl.has("Download export")
        assert "Signing in unlocks" in outsider.texts()
        # the outsider asks for a viewer link, and presses the nurse's own Reopen: nothing happens
        codes = dict(gate._codes)
        outsider.press("New viewer link")
        outsider.update(nurse.uuid("Reopen"), value=True)
        outsider.pump(2.0, until=lambda cl: "Sign in" in cl.notes())
        assert gate._codes == codes and "Sign in (Session tab) to issue viewer links" in outsider.notes()
        assert not audit(app, "reopen_visit")
        n_links = len(audit(app, "issue_viewer_link"))
        nurse.press("New viewer link")
        assert nurse.pump(10, until=lambda cl: len(audit(app, "issue_viewer_link")) == n_links + 1)
        assert len(gate._codes) == len(codes) + 1


# -- 5. client messages: values only, of enabled and visible controls -------------------------------------------
def test_forged_handle_fields_and_presses_of_disabled_controls_are_ignored(app):
    op_view = app.views[0]
    c = app.controller
    with operator(app) as attacker:
        cap = attacker.uuid("Capture")
        attacker.update(cap, update_cb=[])  # the attack of issue 13: it removed Capture's callbacks
        attacker.update(cap, disabled=True, visible=False, label="gone")
        attacker.update(attacker.uuid("Apply head direction"), disabled=False, value=True)  # shown disabled
        attacker.update(attacker.uuid("Apply head direction"), value=True)
        attacker.update(attacker.uuid("Finish sweep"), value=True)  # hidden in the live view
        attacker.update(attacker.uuid("Save result…"), value=True)  # disabled: no result
        attacker.update(attacker.uuid("Tap the surface to"), value="<script>")  # not one of its options
        attacker.pump(1.5)
        assert op_view.btn_capture._impl.update_cb and op_view.btn_capture.label == "Capture"
        assert not op_view.btn_capture.disabled and op_view.btn_capture.visible
        assert op_view.btn_head.disabled and op_view.btn_save.disabled and not op_view.btn_finish.visible
        assert op_view.tap.value in ("Look", "Add region", "Remove region")
        assert c.stage == "live" and not attacker.notifications
    with operator(app) as nurse:  # Capture still works for everyone
        nurse.press("Capture")
        assert nurse.pump(15, until=lambda _: c.stage != "live")
    _back_to_live(app)
    # back in the live view the last result's surface is hidden: a forged tap on it corrects nothing
    import viser._messages as m
    from _ui_standins import PLANE_Z_M

    from woundview.ui.app import R_WORLD_CAMERA

    assert c.result is not None and c.stage == "live"
    n = len(c.versions)
    with operator(app) as attacker:
        attacker.press("Tap the surface to", value="Remove region")
        assert attacker.pump(5.0, until=lambda _: op_view.tap_mode == "remove")
        attacker.send(
            m.SceneNodeClickMessage(
                name="/world/result/mesh",
                instance_index=None,
                ray_origin=(0, 0, 0),
                ray_direction=tuple(R_WORLD_CAMERA @ [0, 0, PLANE_Z_M]),
                screen_pos=(0.5, 0.5),
                modifier=None,
            )
        )
        attacker.pump(1.5)
        attacker.press("Tap the surface to", value="Look")
        attacker.pump(0.5)
    assert len(c.versions) == n


# -- 7. uploads ------------------------------------------------------------------------------------------------
def test_uploads_to_inputs_are_refused_and_nothing_is_held(app):
    import viser._messages as m

    op = app.operator.server
    with operator(app) as attacker:
        target = attacker.uuid("Capture")
        attacker.send(
            m.FileTransferStartUpload(
                source_component_uuid=target,
                transfer_uuid="t1",
                filename="x.bin",
                mime_type="application/octet-stream",
                part_count=300,
                size_bytes=300 * 65536,
            )
        )
        part = b"\0" * 65536
        for i in range(299):  # one part short: an upload held open
            attacker.send(
                m.FileTransferPart(source_component_uuid=target, transfer_uuid="t1", part_index=i, content=part)
            )
        attacker.pump(2.0)
        held = dict(op.gui._current_file_upload_states)
        for cl in op.get_clients().values():
            held.update(cl.gui._current_file_upload_states)
        assert held == {}
        assert app.controller.stage == "live"  # nor did an "upload" to the Capture button press it


def test_a_message_flood_is_read_at_the_capped_rate(app):
    """One connection's messages beyond the per-connection rate are read more slowly (its own reader only);
    another connection is answered meanwhile."""
    from woundview.ui import gated

    t0 = app.operator._pending.throttled
    with operator(app) as attacker, operator(app) as other:
        for _ in range(gated.MESSAGE_BURST * 2):
            attacker.send_camera()
        other.press("Sign in…")
        assert other.pump(10, until=lambda cl: cl.has("Operator name"))
        attacker.pump(1.0, until=lambda _: app.operator._pending.throttled > t0)
    assert app.operator._pending.throttled > t0


# -- 4, 8, 9: sessions, lock-outs, pending connections (a bare gated server each) -------------------------------
@pytest.fixture
def bare(monkeypatch):
    from woundview.ui import gated

    servers = []

    def make(**cfg):
        gate = AccessGate("operator", secure_transport=False, config=AccessConfig(**cfg))
        gs = gated.start_gated_server(gate, host="127.0.0.1", port=0, ssl_context=None, static_root=None)
        servers.append(gs)
        return gs

    monkeypatch.setattr(gated, "WATCHDOG_PERIOD_S", 0.2)
    yield make
    for gs in servers:
        gs.stop()


def _ws_status(port: int, cookie: str, source: str | None = None) -> int:
    from _raw_client import subprotocols
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    try:
        ws = connect(
            f"ws://127.0.0.1:{port}",
            additional_headers={"Cookie": cookie, "Origin": f"http://127.0.0.1:{port}"},
            subprotocols=subprotocols(),
            open_timeout=5,
        )
    except InvalidStatus as exc:
        return exc.response.status_code
    ws.close()
    return 101


def test_idle_expiry_ends_the_session_and_its_reconnect(bare):
    gs = bare(idle_s=1.0)
    cookie = redeem(gs.gate, gs.port)
    ws = RawClient(gs.port, cookie, camera=False)
    ws.pump(5.0, until=lambda cl: cl.closed)  # idle: the watchdog closes it
    assert ws.closed
    assert _ws_status(gs.port, cookie) == 401  # the page's automatic reconnect is not let in
    assert http_get(gs.port, "/", {"Cookie": cookie})[0] == 401
    assert gs.gate.live_sessions() == []


def test_bad_links_never_lock_out_a_valid_session(bare):
    gs = bare(max_failures=5, lockout_s=60)
    cookie = redeem(gs.gate, gs.port)
    for _ in range(6):
        assert http_get(gs.port, "/?k=guess")[0] in (401, 429)
    assert http_get(gs.port, "/?k=guess")[0] == 429  # the address is refused links now
    assert http_get(gs.port, "/", {"Cookie": cookie})[0] == 200  # the session that is in stays in
    assert _ws_status(gs.port, cookie) == 101
    assert http_get(gs.port, "/", {"Cookie": "woundview_operator=forged"})[0] == 429


def test_half_open_connections_are_capped_per_address(bare):
    gs = bare(max_pending_per_address=8)
    cookie = redeem(gs.gate, gs.port)
    socks = []
    try:
        refused_at_connect = 0
        for _ in range(40):  # an address that opens sockets and sends nothing
            s = socket.socket()
            s.bind(("127.0.0.2", 0))
            s.settimeout(3.0)
            try:
                s.connect(("127.0.0.1", gs.port))
            except ConnectionResetError:
                refused_at_connect += 1
                s.close()
                continue
            socks.append(s)
        limits = gs._pending.limits
        t_end = time.monotonic() + 5
        while limits.refused < 32 and time.monotonic() < t_end:  # (in the accept loop, a turn at a time)
            time.sleep(0.05)
        closed = refused_at_connect
        for s in socks:
            s.setblocking(False)
            try:
                closed += s.recv(1) == b""
            except ConnectionResetError:
                closed += 1
            except (BlockingIOError, TimeoutError):
                pass
        assert closed >= 32 and gs._pending.limits.pending("127.0.0.2") <= 8, (closed, limits.refused)
        assert http_get(gs.port, "/", {"Cookie": cookie})[0] == 200  # others still get in
        assert _ws_status(gs.port, cookie) == 101
    finally:
        for s in socks:
            s.close()


# -- minor: repeated headers ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["Host", "Cookie", "Origin"])
def test_a_repeated_header_is_a_400(bare, name):
    gs = bare()
    cookie = redeem(gs.gate, gs.port)
    values = {"Host": f"127.0.0.1:{gs.port}", "Cookie": cookie, "Origin": f"http://127.0.0.1:{gs.port}"}
    lines = [
        "GET / HTTP/1.1",
        f"Host: 127.0.0.1:{gs.port}",
        f"Cookie: {cookie}",
        f"Origin: http://127.0.0.1:{gs.port}",
        f"{name}: {values[name]}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        "Sec-WebSocket-Version: 13",
        "",
        "",
    ]
    with socket.create_connection(("127.0.0.1", gs.port), timeout=5) as s:
        s.sendall("\r\n".join(lines).encode())
        head = s.recv(200).decode(errors="replace")
    assert head.startswith("HTTP/1.1 400"), head


# -- 10. logging never writes codes, cookies or PINs -----------------------------------------------------------------
def test_debug_logging_writes_no_code_cookie_or_pin(app):
    buf = io.StringIO()
    handler = logging.StreamHandler(buf)
    handler.setLevel(logging.DEBUG)
    root = logging.getLogger()
    loggers = [
        root,
        logging.getLogger("websockets"),
        logging.getLogger("websockets.server"),
        logging.getLogger("viser"),
        logging.getLogger("woundview"),
    ]
    levels = [lg.level for lg in loggers]
    root.addHandler(handler)
    for lg in loggers:
        lg.setLevel(logging.DEBUG)
    try:
        code = app.operator.gate.issue_link().split("k=", 1)[1]
        status, headers, _ = http_get(app.operator.port, f"/?k={code}")
        cookie = headers["set-cookie"].split(";", 1)[0]
        with RawClient(app.operator.port, cookie) as cl:
            assert cl.pump(10, until=lambda c: c.has("Sign in…"))
            said = sign_in(cl, "nurse1", "2468")
        assert "Signed in" in said
        logging.getLogger("woundview.test").debug("request %s cookie %s", f"GET /?k={code}", f"Cookie: {cookie}")
    finally:
        root.removeHandler(handler)
        for lg, lv in zip(loggers, levels):
            lg.setLevel(lv)
    text = buf.getvalue()
    assert "k=<redacted>" in text and "Cookie: <redacted>" in text  # written at DEBUG, redacted
    assert code not in text and cookie.split("=", 1)[1] not in text
    assert "2468" not in text


# -- minor: what decides what a save makes current is audited ---------------------------------------------------
def test_finish_sweep_back_to_live_and_the_shown_version_are_audited(tmp_path):
    from types import SimpleNamespace

    import viser

    from woundview.ui.app import View
    from woundview.ui.records import AppRecords

    records = AppRecords.open(tmp_path / "data")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        c = standin_controller(tmp_path / "data", records, replay=False, max_frames=50)
        v = View(server, c, operator=True, about_html="")
        ev = SimpleNamespace(client=None, client_id=7)
        assert c.start_capture("t").ok
        for i in range(12):
            c.on_frame(synthetic_frame(i))
        v._on_finish(ev)
        assert c.stage == "result", c.message
        from woundview.records import Actor

        assert c.correct_at_pixel(
            0, int(K.cx), int(K.cy), "remove", actor=Actor("nurse1", "operator", "t"), confirm=True
        ).ok  # a second version
        v.version_dd.value = v.version_dd.options[0]  # the operator picks version 1
        v._on_version(SimpleNamespace(client=object(), client_id=7))
        v._on_live(ev)
        rows = records.store.audit_entries()
        acts = [r["action"] for r in rows]
        assert "capture_finish" in acts and "back_to_live" in acts
        (shown,) = [r for r in rows if r["action"] == "show_version"]
        assert shown["detail"] == {"version": 1} and shown["actor"] == "operator link (client 7)"
    finally:
        server.stop()
        records.close()
