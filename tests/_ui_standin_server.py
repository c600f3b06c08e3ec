"""``python tests/_ui_standin_server.py DATA`` — the app on the synthetic source and stand-in pipeline.

Prints the same two stdout lines as ``woundview serve``; used by the browser
tests when the real pipeline is not installed, and by scripts/bench_serve.py.
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path

from _ui_standins import SyntheticSource, standin_load, standin_measure, standin_remeasure, standin_view

from woundview.ui.access import AccessConfig
from woundview.ui.pipeline import Pipeline
from woundview.ui.server import AppOptions, start_app


def main() -> None:
    out, sys.stdout = sys.stdout, sys.stderr
    opts = AppOptions(port=0, data=Path(sys.argv[1]), access=AccessConfig(max_sessions=16))
    pipeline = Pipeline(
        standin_measure,
        standin_view,
        standin_remeasure,
        standin_load,
        segment=lambda rgb: (rgb[..., 0] > 150) & (rgb[..., 1] < 90),
        about={"model": "stand-in threshold", "licence": "CC BY-NC 4.0", "training_data": "none"},
    )
    app = start_app(opts, pipeline, source=SyntheticSource(frames=30))
    print(f"operator: {app.new_operator_link()}", file=out, flush=True)
    print(f"viewer: {app.new_viewer_link()}", file=out, flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    done.wait()
    app.stop()


if __name__ == "__main__":
    main()
