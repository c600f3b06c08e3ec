"""Load benchmark of ``woundview serve``: 1 operator + N viewers as raw websocket clients (no browser).

    python scripts/bench_serve.py [--source phantom:pis4] [--viewers 3] [--seconds 20] [--capture]

The app runs in this process (so links can be issued for every client); the
clients run in a separate process so they do not share the server's GIL.
Reported per client: live point-cloud updates per second, bytes per second,
and with ``--capture`` the time from the end of the sweep to the measurement
panel arriving at the operator's client.  Targets (issue 6): ≥ 10 updates/s
for every client, ≲ 2 MB/s per client, sweep end → measurements ≤ 5 s.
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
    import zstandard
    from websockets.sync.client import connect

    import viser

    dec = zstandard.ZstdDecompressor()
    ws = connect(f"ws://127.0.0.1:{port}", additional_headers={"Cookie": cookie, "Origin": f"http://127.0.0.1:{port}"},
                 subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=10)
    clouds, nbytes, measured_at = [], 0, None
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
            inner = msgspec.msgpack.decode(dec.decompress(raw[16:16 + csize], max_output_size=size))
            for m in inner["messages"]:
                if m.get("type") == "PointCloudMessage" and m.get("name") == "/world/live" and now >= start_at:
                    clouds.append(now)
                if measured_at is None and "data-testid='measurements'" in json.dumps(m.get("props", m.get("updates", {})),
                                                                                      default=str):
                    measured_at = now
    finally:
        ws.close()
    span = (clouds[-1] - clouds[0]) if len(clouds) > 1 else float("nan")
    q.put({"client": name, "updates": len(clouds), "updates_per_s": (len(clouds) - 1) / span if len(clouds) > 1 else 0,
           "bytes_per_s": nbytes / seconds, "measurements_at": measured_at})


def _redeem(gate, port: int) -> str:
    code = gate.issue_link().split("k=", 1)[1]
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.request("GET", f"/?k={code}")
    r = c.getresponse()
    r.read()
    if r.status != 302:
        raise SystemExit(f"could not redeem a link: HTTP {r.status}")
    return r.getheader("Set-Cookie").split(";", 1)[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default="phantom:pis4")
    ap.add_argument("--viewers", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--capture", action="store_true", help="also time sweep end → measurements at the operator")
    ap.add_argument("--standin", action="store_true", help="the tests' synthetic source and stand-in pipeline")
    ap.add_argument("--data", type=Path, default=Path("/tmp/woundview-bench-serve"))
    args = ap.parse_args()
    sys.stdout, out = sys.stderr, sys.stdout

    from woundview.ui.access import AccessConfig
    from woundview.ui.server import AppOptions, start_app

    opts = AppOptions(source=args.source, port=0, data=args.data, access=AccessConfig(max_sessions=32))
    source = None
    if args.standin:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from _ui_standins import (SyntheticSource, standin_load, standin_measure, standin_remeasure,
                                  standin_view)

        from woundview.ui.server import Pipeline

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
        cookies += [(f"viewer {i + 1}", app.viewer.port, _redeem(app.viewer.gate, app.viewer.port))
                    for i in range(args.viewers)]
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
            row = {"client": r["client"], "live updates/s": round(r["updates_per_s"], 1),
                   "kB/s": round(r["bytes_per_s"] / 1e3, 1)}
            if r["client"] == "operator" and args.capture:
                row["sweep end → measurements (s)"] = (None if r["measurements_at"] is None or c.sweep_end_s is None
                                                       else round(r["measurements_at"] - c.sweep_end_s, 2))
            rows.append(row)
        summary = {"source": args.source if not args.standin else "stand-in", "viewers": args.viewers,
                   "seconds": args.seconds, "point_budget": opts.live.point_budget, "clients": rows,
                   "server_sweep_to_result_s": c.sweep_to_result_s}
        print(json.dumps(summary, indent=2), file=out)
    finally:
        app.stop()


if __name__ == "__main__":
    main()
