"""Load benchmark of ``woundview serve``: 1 operator + N viewers as raw websocket clients (no browser).

    python scripts/bench_serve.py [--source phantom:pis4] [--viewers 3] [--seconds 20] [--capture]
    python scripts/bench_serve.py --security [--standin] [--attackers 6] [--idle 300] [--trials 5]
    python scripts/bench_serve.py --new-viewer [--standin] [--pages 3] [--viewport 820x1180]

The app runs in this process (so links can be issued for every client); the
clients run in a separate process so they do not share the server's GIL.
Reported per client: live point-cloud updates per second, bytes per second,
and with ``--capture`` the time from the end of the sweep to the numbers
arriving at the operator's client: first the outline's (shown as preliminary,
``sweep end → numbers``), then the checked result (``→ measurements``).  Targets (issue 6): ≥ 10 updates/s
for every client, ≲ 2 MB/s per client, sweep end → measurements ≤ 5 s.

``--security`` (issue 13) times the legitimate operator's Capture — the press
sent on its open websocket until the status line says the capture started —
with nobody else, under a sign-in flood (``--attackers`` operator-link holders
pressing a keypad key and Sign in as fast as they can, each with a made-up
name, so every check is a key derivation), and under ``--idle`` half-open
sockets (opened from another loopback address, sending nothing, reopened as
soon as the server closes them); under the idle sockets it also times a fresh
page load (cookie GET / and a new websocket).  Target: Capture ≤ 2 s.

``--new-viewer`` (issue 14) captures a sweep, waits for its result and finer
mesh, then opens ``--pages`` new viewer pages one after another in headless
Chromium (/usr/bin/chromium, as the browser test): per page, the time from
opening its link until its 3D view is drawn (a quarter of the view's middle
half not background, from screenshots: a screenshot waits for the page's next
frame, so a long frame is counted whole) and the page's longest frame (the
largest gap between requestAnimationFrame callbacks in its first seconds);
and a raw websocket client's time from connecting to the mesh's message.
Target: ≤ 2–3 s on a quiet machine (it was 16.4 s: viser's client prefiltered
an HDR environment map in one frame of 20 s and more in software WebGL).
"""

from __future__ import annotations

import argparse
import http.client
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path


def _client(name: str, port: int, cookie: str, seconds: float, start_at: float, q) -> None:
    import msgspec
    import viser
    import zstandard
    from websockets.sync.client import connect

    dec = zstandard.ZstdDecompressor()
    ws = connect(
        f"ws://127.0.0.1:{port}",
        additional_headers={"Cookie": cookie, "Origin": f"http://127.0.0.1:{port}"},
        subprotocols=[f"viser-v{viser.__version__}"],
        max_size=None,
        open_timeout=10,
    )
    clouds, nbytes, measured_at, first_numbers_at = [], 0, None, None
    t_end = start_at + seconds
    try:
        while time.monotonic() < t_end:
            try:
                raw = ws.recv(timeout=max(0.05, t_end - time.monotonic()))
            except TimeoutError:
                break
            now = time.monotonic()
            if now >= start_at:
                nbytes += len(raw)
            size = int.from_bytes(raw[:8], "little")
            csize = int.from_bytes(raw[8:16], "little")
            inner = msgspec.msgpack.decode(dec.decompress(raw[16 : 16 + csize], max_output_size=size))
            for m in inner["messages"]:
                if m.get("type") == "PointCloudMessage" and m.get("name") == "/world/live" and now >= start_at:
                    clouds.append(now)
                props = json.dumps(m.get("props", m.get("updates", {})), default=str)
                if first_numbers_at is None and "data-testid='measurements" in props:  # preliminary or final
                    first_numbers_at = now
                if measured_at is None and "data-testid='measurements'" in props:
                    measured_at = now
    finally:
        ws.close()
    span = (clouds[-1] - clouds[0]) if len(clouds) > 1 else float("nan")
    q.put(
        {
            "client": name,
            "updates": len(clouds),
            "updates_per_s": (len(clouds) - 1) / span if len(clouds) > 1 else 0,
            "bytes_per_s": nbytes / seconds,
            "measurements_at": measured_at,
            "first_numbers_at": first_numbers_at,
        }
    )


def _redeem(gate, port: int) -> str:
    code = gate.issue_link().split("k=", 1)[1]
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.request("GET", f"/?k={code}")
    r = c.getresponse()
    r.read()
    if r.status != 302:
        raise SystemExit(f"could not redeem a link: HTTP {r.status}")
    return r.getheader("Set-Cookie").split(";", 1)[0]


def _attacker(port: int, cookie: str, stop_at: float, q) -> None:
    """An operator-link holder without a PIN: opens the sign-in dialog, then presses a key and Sign in in a loop."""
    import random

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _raw_client import RawClient

    sent = 0
    try:
        c = RawClient(port, cookie)
        c.pump(20, until=lambda cl: cl.has("Sign in…"))
        c.press("Sign in…")
        c.pump(20, until=lambda cl: cl.has("Operator name"))
        name, ok = c.uuid("Operator name"), c.uuid("Sign in")
        keys = [u for u, g in c.gui.items() if g["type"] == "GuiButtonGroupMessage" and "5" in g["props"]["options"]]
        q.put({"attacker_ready": True, "keys": len(keys)})
        while time.monotonic() < stop_at:
            c.update(name, value=f"guess{random.randrange(10**6)}")
            c.update(keys[0], value="456"[(sent // 3) % 3])  # a changed key each time (an unchanged value is no press)
            c.update(ok, value=True)
            sent += 3
            # just under the per-client GUI rate, so nearly every try is a key derivation: together the
            # attackers offer more checks than the sign-in workers can do (the worst case for everyone else)
            c.pump(0.16)
        c.close()
    except Exception as exc:
        q.put({"attacker_error": repr(exc)})
    q.put({"attacker_sent": sent})


def _operator(port: int, cookie: str, trials: int, q, ready, reset, connected=None) -> None:
    """The legitimate operator on its open page: press Capture, time until the status says it started."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _raw_client import RawClient

    c = RawClient(port, cookie)
    c.pump(30, until=lambda cl: cl.has("Capture"))
    if connected is not None:
        connected.set()
    status = next(u for u, g in c.gui.items() if "data-testid='status'" in str(g["props"].get("content", "")))

    def stage(cl) -> str:
        html = str(cl.gui[status]["props"].get("content", ""))
        return html.split("data-stage='", 1)[1].split("'", 1)[0] if "data-stage='" in html else "?"

    out = []
    for _ in range(trials):
        ready.wait(60)
        ready.clear()
        c.pump(30, until=lambda cl: stage(cl) == "live")
        t0 = time.monotonic()
        c.press("Capture")
        got = c.pump(30, until=lambda cl: stage(cl) in ("waiting", "capturing", "processing", "result"))
        out.append(round(time.monotonic() - t0, 3) if got else None)
        reset.set()
    c.close()
    q.put({"capture_s": out})


def _page_load(port: int, cookie: str) -> float | None:
    """A fresh page: GET / with the cookie, then a websocket until the first GUI element arrives."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _raw_client import RawClient, http_get

    t0 = time.monotonic()
    try:
        while True:  # a connection refused at accept (the pending cap full) is retried, as a browser does
            try:
                if http_get(port, "/", {"Cookie": cookie}, timeout=30)[0] != 200:
                    return None
                break
            except (ConnectionResetError, ConnectionRefusedError):
                if time.monotonic() - t0 > 30:
                    return None
                time.sleep(0.2)
        c = RawClient(port, cookie, timeout=30)
        ok = c.pump(30, until=lambda cl: cl.has("Capture"))
        c.close()
        return round(time.monotonic() - t0, 3) if ok else None
    except Exception:
        return None


def _idle_process(port_q, n: int, go, stop, addresses: int, q) -> None:
    """:func:`_idle_sockets` in a process of its own, started before the server's open-file limit is lowered
    (its descriptors are not the server's); it waits for ``go``."""
    go.wait(900)
    port = port_q.get(timeout=10)
    try:
        q.put({"idle": _idle_sockets(port, n, stop, addresses)})
    except Exception as exc:
        q.put({"idle": {"error": repr(exc)}})


def _idle_sockets(port: int, n: int, stop, addresses: int = 1) -> dict:
    """``n`` half-open sockets from 127.0.0.2 (and the next ``addresses`` − 1) that send nothing, each reopened
    when the server closes it."""
    import selectors
    import socket as so

    sel = selectors.DefaultSelector()
    stats = {"opened": 0}

    def open_one() -> None:
        s = so.socket()
        s.setblocking(False)
        s.bind((f"127.0.0.{2 + stats['opened'] % addresses}", 0))
        try:
            s.connect_ex(("127.0.0.1", port))
        except OSError:
            s.close()
            return
        sel.register(s, selectors.EVENT_READ)
        stats["opened"] += 1

    for _ in range(n):
        open_one()
    while not stop.is_set():
        for key, _ in sel.select(timeout=0.2):
            s = key.fileobj
            try:
                data = s.recv(1)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:
                sel.unregister(s)
                s.close()
                open_one()
    for key in list(sel.get_map().values()):
        key.fileobj.close()
    return stats


def security(args) -> None:
    """Capture response of the legitimate operator: alone, under a sign-in flood, under idle sockets."""
    import statistics
    import threading

    from woundview.ui.access import AccessConfig
    from woundview.ui.pipeline import Pipeline
    from woundview.ui.server import AppOptions, start_app

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import shutil

    from _ui_standins import SyntheticSource, standin_load, standin_measure, standin_remeasure, standin_view

    shutil.rmtree(args.data, ignore_errors=True)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    idle_go, idle_stop, idle_port = ctx.Event(), ctx.Event(), ctx.Queue()
    idle_proc = ctx.Process(
        target=_idle_process, args=(idle_port, args.idle, idle_go, idle_stop, args.idle_addresses, q)
    )
    idle_proc.start()
    if args.nofile:  # the server's limit only (the issue's 256): the attackers were started before
        import resource

        resource.setrlimit(resource.RLIMIT_NOFILE, (args.nofile, args.nofile))
    opts = AppOptions(port=0, data=args.data, access=AccessConfig(max_sessions=32, max_connections=32))
    if args.standin:
        pipeline, source = (
            Pipeline(standin_measure, standin_view, standin_remeasure, standin_load),
            SyntheticSource(frames=30),
        )
    else:
        from woundview.ui.pipeline import default_pipeline

        pipeline, source = default_pipeline(), None
    app = start_app(opts, pipeline, source=source)
    c = app.controller
    c.records.store.create_operator("nurse1", "2468", "operator")  # else a sign-in would create the first admin
    port = app.operator.port
    idle_port.put(port)
    rows = {}

    def reset_loop(ready, reset, stop) -> None:
        while not stop.is_set():
            ready.set()
            if not reset.wait(1.0):
                continue
            reset.clear()
            t_end = time.monotonic() + 120
            while c.busy and time.monotonic() < t_end:
                if c.stage in ("waiting", "capturing"):
                    c.finish_sweep("bench")
                time.sleep(0.05)
            c.go_live()

    try:
        for scenario in ("alone", "sign-in flood", "idle sockets"):
            ready, reset, stop = ctx.Event(), ctx.Event(), threading.Event()
            extra = []
            idle_stats: dict = {}
            stop_at = time.monotonic() + 600
            if scenario == "sign-in flood":
                extra = [
                    ctx.Process(target=_attacker, args=(port, _redeem(app.operator.gate, port), stop_at, q))
                    for _ in range(args.attackers)
                ]
            for p in extra:
                p.start()

            def logins() -> int:
                return sum(len(c.records.store.audit_entries(action=a)) for a in ("login_failed", "login_refused"))

            # the operator's page is open before the attack starts (a new page may have to wait, see below)
            page_cookie = _redeem(app.operator.gate, port)
            connected = ctx.Event()
            op = ctx.Process(
                target=_operator, args=(port, _redeem(app.operator.gate, port), args.trials, q, ready, reset, connected)
            )
            op.start()
            connected.wait(120)
            idle_thread = None
            if scenario == "idle sockets":
                idle_thread = idle_proc
                idle_go.set()
            if extra or idle_thread:
                time.sleep(5.0)  # the attack under way
            n_audit0, t_audit0 = logins(), time.monotonic()
            rl = threading.Thread(target=reset_loop, args=(ready, reset, stop), daemon=True)
            rl.start()
            res, attack = q.get(timeout=600), []
            while "capture_s" not in res:
                attack.append(res)
                res = q.get(timeout=600)
            page = _page_load(port, page_cookie)
            stop.set()
            op.join(30)
            for p in extra:
                p.kill()
                p.join(10)
            while not q.empty():
                attack.append(q.get())
            if idle_thread is not None:
                idle_stop.set()
                idle_thread.join(60)
                while not q.empty():
                    attack.append(q.get())
                idle_stats = next((a["idle"] for a in attack if "idle" in a), {})
            times = [t for t in res["capture_s"] if t is not None]
            rows[scenario] = {
                "capture_s": res["capture_s"],
                "capture_median_s": round(statistics.median(times), 3) if times else None,
                "capture_max_s": max(times) if len(times) == len(res["capture_s"]) else None,
                "fresh_page_load_s": page,
                "sign_in_checks_audited_meanwhile": logins() - n_audit0,
                "sign_in_checks_per_s": round((logins() - n_audit0) / (time.monotonic() - t_audit0), 1),
                **({"attackers_ready": sum(1 for a in attack if a.get("attacker_ready"))} if attack else {}),
                **(
                    {"attacker_errors": [a for a in attack if "attacker_error" in a]}
                    if any("attacker_error" in a for a in attack)
                    else {}
                ),
                "pending_refused": app.operator._pending.limits.refused,
                **({"idle_sockets": idle_stats} if idle_stats else {}),
            }
            print(scenario, rows[scenario], file=sys.stderr)
            c.go_live()
        print(
            json.dumps(
                {
                    "source": "stand-in" if args.standin else args.source,
                    "attackers": args.attackers,
                    "idle": args.idle,
                    "idle_addresses": args.idle_addresses,
                    "nofile": args.nofile,
                    "trials": args.trials,
                    "target_s": 2.0,
                    "scenarios": rows,
                },
                indent=2,
            ),
            file=sys.__stdout__,
        )
    finally:
        idle_stop.set()
        idle_go.set()
        idle_proc.join(30)
        app.stop()


#: counts the page's frames from its first script on (a blocked page, e.g. one long WebGL frame, shows as a gap)
_FRAMES_JS = (
    "window.__frames = []; const loop = () => { if (window.__frames.length < 20000) "
    "window.__frames.push(performance.now()); requestAnimationFrame(loop); }; requestAnimationFrame(loop);"
    # viser decodes the websocket in a worker: its first message to the page is the scene's first data
    "const W = window.Worker; window.Worker = function (...a) { const w = new W(...a); "
    "w.addEventListener('message', () => { if (window.__data === undefined) window.__data = "
    "performance.now(); }); return w; }; window.Worker.prototype = W.prototype;"
)


def _drawn_fraction(page) -> float:
    import cv2
    import numpy as np

    box = page.locator("canvas[data-engine]").first.bounding_box(timeout=300000)
    clip = {"x": box["x"], "y": box["y"] + box["height"] * 0.25, "width": box["width"], "height": box["height"] * 0.5}
    img = cv2.imdecode(
        np.frombuffer(page.screenshot(clip=clip, timeout=300000, animations="disabled"), np.uint8), cv2.IMREAD_COLOR
    )
    return float((np.abs(img.astype(np.int16) - 255).max(axis=2) > 40).mean())


def _raw_first_mesh(port: int, cookie: str, timeout: float = 60.0) -> float | None:
    """Seconds from opening a websocket until the result mesh's message arrives (None: not within ``timeout``)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _raw_client import RawClient

    t0 = time.monotonic()
    c = RawClient(port, cookie, timeout=30)
    seen: list[float] = []
    take = c._take

    def spy(raw: bytes) -> None:
        if not seen and b"/world/result/mesh" in _inner(raw):
            seen.append(time.monotonic() - t0)
        take(raw)

    c._take = spy
    c.pump(timeout, until=lambda _c: bool(seen))
    c.close()
    return round(seen[0], 3) if seen else None


def _inner(raw: bytes) -> bytes:
    import zstandard

    size = int.from_bytes(raw[:8], "little")
    csize = int.from_bytes(raw[8:16], "little")
    return zstandard.ZstdDecompressor().decompress(raw[16 : 16 + csize], max_output_size=size)


def new_viewer(args) -> None:
    """A sweep's result on screen, then new viewer pages: link opened → 3D view drawn."""
    import shutil

    from woundview.ui.access import AccessConfig
    from woundview.ui.server import AppOptions, start_app

    chromium = Path("/usr/bin/chromium")
    if not chromium.exists():
        raise SystemExit("--new-viewer needs /usr/bin/chromium (apt-get install -y chromium) and playwright")
    from playwright.sync_api import sync_playwright

    shutil.rmtree(args.data, ignore_errors=True)
    pipeline, source = _pipeline(args)
    app = start_app(
        AppOptions(source=args.source, port=0, data=args.data, access=AccessConfig(max_sessions=64)),
        pipeline,
        source=source,
    )
    c = app.controller
    width, height = (int(v) for v in args.viewport.lower().split("x"))
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 300 and c.cloud_updates < 10:  # the phantom's first pass renders slowly
            time.sleep(0.5)
        print(c.start_capture("bench").message, file=sys.stderr)
        while c.stage != "result" and time.monotonic() - t0 < 900:
            time.sleep(0.5)
        if c.stage != "result":
            raise SystemExit(f"no result: the app is at {c.stage!r}")
        while getattr(c.result, "_browser_mesh_fine", None) is None and time.monotonic() - t0 < 960:
            time.sleep(0.5)  # the finer mesh replaces the first one: measure the page a viewer gets later
        time.sleep(2.0)
        rows = []
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=str(chromium),
                args=["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"],
            )
            try:
                for i in range(args.pages):
                    ctx = browser.new_context(viewport={"width": width, "height": height})
                    ctx.add_init_script(_FRAMES_JS)
                    page = ctx.new_page()
                    url = app.new_viewer_link()
                    t_open, wall_open = time.monotonic(), time.time()
                    page.goto(url)
                    loaded_s = time.monotonic() - t_open
                    frac = 0.0
                    while time.monotonic() - t_open < 300:
                        frac = _drawn_fraction(page)
                        if frac >= 0.25:
                            break
                    drawn_s = time.monotonic() - t_open
                    frames = page.evaluate("window.__frames")
                    data_ms = page.evaluate("window.__data === undefined ? null : window.__data")
                    origin_ms = page.evaluate("performance.timeOrigin")  # epoch ms: the clock of wall_open
                    gaps = [b - a for a, b in zip(frames, frames[1:])]
                    rows.append(
                        {
                            "page": i + 1,
                            "link → page loaded (s)": round(loaded_s, 2),
                            "link → first scene data (s)": None
                            if data_ms is None
                            else round((origin_ms + data_ms) / 1000 - wall_open, 2),
                            "link → 3D view drawn (s)": round(drawn_s, 2) if frac >= 0.25 else None,
                            "longest frame (s)": round(max(gaps) / 1000, 2) if gaps else None,
                            "drawn fraction": round(frac, 2),
                        }
                    )
                    print(rows[-1], file=sys.stderr)
                    ctx.close()
            finally:
                browser.close()
        raw = [_raw_first_mesh(app.viewer.port, _redeem(app.viewer.gate, app.viewer.port)) for _ in range(3)]
        print(
            json.dumps(
                {
                    "source": "stand-in" if args.standin else args.source,
                    "viewport": args.viewport,
                    "pages": rows,
                    "raw websocket: connect → mesh message (s)": raw,
                    "target_s": "≤ 2–3 on a quiet machine",
                },
                indent=2,
            ),
            file=sys.__stdout__,
        )
    finally:
        app.stop()


def _pipeline(args):
    """(pipeline, source): the real one on ``--source``, or the tests' stand-in with its synthetic source."""
    if args.standin:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from _ui_standins import SyntheticSource, standin_load, standin_measure, standin_remeasure, standin_view

        from woundview.ui.pipeline import Pipeline

        return Pipeline(standin_measure, standin_view, standin_remeasure, standin_load), SyntheticSource(frames=30)
    from woundview.ui.pipeline import default_pipeline

    return default_pipeline(), None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default="phantom:pis4")
    ap.add_argument("--viewers", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--capture", action="store_true", help="also time sweep end → measurements at the operator")
    ap.add_argument("--standin", action="store_true", help="the tests' synthetic source and stand-in pipeline")
    ap.add_argument("--data", type=Path, default=Path("/tmp/woundview-bench-serve"))
    ap.add_argument("--security", action="store_true", help="Capture response under a sign-in flood and idle sockets")
    ap.add_argument("--attackers", type=int, default=6)
    ap.add_argument("--idle", type=int, default=300)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--idle-addresses", type=int, default=1, help="loopback addresses the idle sockets come from")
    ap.add_argument("--nofile", type=int, default=None, help="open-file limit of the server process (e.g. 256)")
    ap.add_argument(
        "--new-viewer",
        action="store_true",
        help="after a sweep: new viewer pages in headless Chromium, link → 3D view drawn",
    )
    ap.add_argument("--pages", type=int, default=3, help="--new-viewer: pages opened one after another")
    ap.add_argument("--viewport", default="820x1180", help="--new-viewer: the pages' size, WIDTHxHEIGHT")
    args = ap.parse_args()
    if args.new_viewer:
        sys.stdout = sys.stderr
        new_viewer(args)
        return
    if args.security:
        sys.stdout = sys.stderr
        security(args)
        return
    sys.stdout, out = sys.stderr, sys.stdout

    from woundview.ui.access import AccessConfig
    from woundview.ui.server import AppOptions, start_app

    opts = AppOptions(source=args.source, port=0, data=args.data, access=AccessConfig(max_sessions=32))
    source = None
    if args.standin:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from _ui_standins import SyntheticSource, standin_load, standin_measure, standin_remeasure, standin_view

        from woundview.ui.pipeline import Pipeline

        pipeline = Pipeline(standin_measure, standin_view, standin_remeasure, standin_load)
        source = SyntheticSource(frames=30)
    else:
        from woundview.ui.pipeline import default_pipeline

        pipeline = default_pipeline()
    app = start_app(opts, pipeline, source=source)
    c = app.controller
    try:
        # Warm up: a phantom renders its first pass slowly and then replays from memory.
        t0 = time.monotonic()
        while time.monotonic() - t0 < 180:
            n0 = c.cloud_updates
            time.sleep(2.0)
            if (c.cloud_updates - n0) / 2.0 >= 9:
                break
        print(f"warm-up {time.monotonic() - t0:.0f} s", file=sys.stderr)
        cookies = [("operator", app.operator.port, _redeem(app.operator.gate, app.operator.port))]
        cookies += [
            (f"viewer {i + 1}", app.viewer.port, _redeem(app.viewer.gate, app.viewer.port)) for i in range(args.viewers)
        ]
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        start_at = time.monotonic() + 3.0  # connect and receive the initial scene first
        procs = [ctx.Process(target=_client, args=(n, p, ck, args.seconds, start_at, q)) for n, p, ck in cookies]
        for p in procs:
            p.start()
        if args.capture:
            time.sleep(max(0.0, start_at - time.monotonic()) + 1.0)
            print(c.start_capture("bench").message, file=sys.stderr)
        results = [q.get(timeout=args.seconds + 120) for _ in procs]
        for p in procs:
            p.join(10)
        rows = []
        for r in sorted(results, key=lambda r: r["client"]):
            row = {
                "client": r["client"],
                "live updates/s": round(r["updates_per_s"], 1),
                "kB/s": round(r["bytes_per_s"] / 1e3, 1),
            }
            if r["client"] == "operator" and args.capture:

                def after(t):
                    return None if t is None or c.sweep_end_s is None else round(t - c.sweep_end_s, 2)

                # the numbers on screen: the outline's (preliminary, issue 14's target), then the checked result
                row["sweep end → numbers (s)"] = after(r["first_numbers_at"])
                row["sweep end → measurements (s)"] = after(r["measurements_at"])
            rows.append(row)
        summary = {
            "source": args.source if not args.standin else "stand-in",
            "viewers": args.viewers,
            "seconds": args.seconds,
            "point_budget": opts.live.point_budget,
            "clients": rows,
            "server_sweep_to_preliminary_s": c.sweep_to_preliminary_s,
            "server_sweep_to_result_s": c.sweep_to_result_s,
            # where the time went (the pipeline's own stages), so a slow run can be told from a slow page
            "pipeline_timings_s": dict(getattr(getattr(c.result, "result", None), "timings_s", {}) or {}),
        }
        print(json.dumps(summary, indent=2), file=out)
    finally:
        app.stop()


if __name__ == "__main__":
    main()
