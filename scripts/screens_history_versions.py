"""Screenshots of the History tab's "Versions (old pipeline vs new)" folder at tablet sizes, in headless Chromium.

Builds a small records store (two visits of one wound, each measured with the default mesher and re-analysed
with Poisson, so each visit holds two versions whose numbers differ), serves it, signs in, reopens the most
recent visit, opens the History tab, brings the Versions table into view and saves

    docs/screenshots/15-history-versions-portrait.png    (820 x 1180)
    docs/screenshots/15-history-versions-landscape.png   (1180 x 820)

Usage: .venv/bin/python scripts/screens_history_versions.py [--out docs/screenshots] [--keep]

Every wait is bounded; the server is always stopped at the end.  Uses Debian's /usr/bin/chromium (never
``playwright install``).
"""

from __future__ import annotations

import argparse
import queue
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from _browser import dismiss_notifications  # noqa: E402 — the browser test's own

WV = str(ROOT / ".venv" / "bin" / "woundview")
CHROMIUM = "/usr/bin/chromium"
SIZES = {"portrait": {"width": 820, "height": 1180}, "landscape": {"width": 1180, "height": 820}}
USER, PIN = "nurse1", "2468"
FOLDER = "Versions (old pipeline vs new)"


def say(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(args: list[str], timeout: float, stdin: str | None = None) -> str:
    say("$ " + " ".join(str(a) for a in args))
    r = subprocess.run([str(a) for a in args], input=stdin, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"failed ({r.returncode}): {' '.join(map(str, args))}\n{r.stdout}\n{r.stderr}")
    return r.stdout


def build_store(tmp: Path) -> tuple[Path, Path]:
    data = tmp / "data"
    caps = []
    for seed, date in ((3201, "2026-11-20"), (3202, "2026-12-04")):
        cap = tmp / f"cap{seed}"
        run([WV, "phantom", cap, "--random", seed, "--frames", 16], timeout=600)
        run(
            [WV, "store", "add", cap, "--patient", "P-0042", "--wound", "W1", "--visit-date", date, "--data", data],
            timeout=900,
        )
        caps.append(cap)
    print(run([WV, "reanalyze", "--data", data, "--all", "--workers", 2, "--mesher", "poisson"], timeout=1200))
    run([WV, "users", "add", USER, "--role", "admin", "--pin-stdin", "--data", data], timeout=120, stdin=PIN + "\n")
    return data, caps[-1]


class Server:
    """``woundview serve`` on free ports; its stdout's two links read with a bounded wait."""

    def __init__(self, data: Path, source: Path, log: Path):
        self.data = data
        self.log = open(log, "w")
        self.proc = subprocess.Popen(
            [WV, "serve", "--source", str(source), "--port", "0", "--viewer-port", "0", "--data", str(data)],
            stdout=subprocess.PIPE,
            stderr=self.log,
            text=True,
            cwd=ROOT,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.strip())

    def operator_link(self, timeout: float = 300) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise SystemExit(f"woundview serve ended ({self.proc.returncode}); see {self.log.name}")
            try:
                line = self.lines.get(timeout=1.0)
            except queue.Empty:
                continue
            if line.startswith("operator: "):
                return line.split(" ", 1)[1]
        raise SystemExit(f"no operator link from woundview serve within {timeout:.0f} s; see {self.log.name}")

    def new_link(self) -> str:
        out = run([WV, "serve", "--new-link", "--data", self.data], timeout=60).strip()
        m = re.search(r"operator: (\S+)", out)
        if not m:
            raise SystemExit(f"no link in {out!r}")
        return m.group(1)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.log.close()


def open_tab(page, name: str) -> None:
    from playwright.sync_api import expect

    tab = page.get_by_role("tab", name=name)
    tab.click(timeout=90000)
    expect(tab).to_have_attribute("aria-selected", "true", timeout=30000)


#: scroll every scrolled box around the element so that the element's top lies at the top of the panel
SCROLL_TO_TOP = """(el) => {
  for (let p = el.parentElement; p; p = p.parentElement) {
    const s = getComputedStyle(p);
    if (/(auto|scroll)/.test(s.overflowY) && p.scrollHeight > p.clientHeight + 1) {
      p.scrollTop += el.getBoundingClientRect().top - p.getBoundingClientRect().top - 8;
    }
  }
}"""

#: the rendered table's width against the box it is shown in (is anything cut off or scrolled sideways?)
TABLE_FIT = """(el) => { const t = el.querySelector('table'); if (!t) return null;
  const r = t.getBoundingClientRect(), b = el.getBoundingClientRect();
  const cell = t.querySelector('td'), cs = cell ? getComputedStyle(cell) : null;
  return {table_w: Math.round(r.width), box_w: Math.round(b.width), table_h: Math.round(r.height),
          overflow_px: Math.max(0, Math.round(r.right - b.right)), rows: t.querySelectorAll('tr').length,
          cols: [...t.querySelectorAll('tr:first-child th')].map((th) => Math.round(th.getBoundingClientRect().width)),
          font: cs && cs.fontSize, padding: cs && cs.padding}; }"""


def shoot(page, link: str, size: str, out: Path) -> None:
    from playwright.sync_api import expect

    say(f"{size}: opening the operator link")
    resp = page.goto(link, timeout=120000)
    assert resp is not None and resp.status == 200, resp and resp.status
    # the app's state is shared: a page opened after a reopen may go straight to the Result tab (status hidden)
    expect(page.locator("[data-testid=status]").first).to_be_attached(timeout=120000)
    dismiss_notifications(page)
    open_tab(page, "Session")
    page.get_by_role("button", name="Sign in…").first.click(timeout=90000)
    dialog = page.get_by_role("dialog")
    dialog.get_by_role("textbox").first.fill(USER, timeout=60000)
    for k in PIN:
        dialog.get_by_role("button", name=k, exact=True).click(timeout=60000)
    expect(dialog.get_by_text("PIN: " + "•" * len(PIN))).to_be_visible(timeout=30000)
    dialog.get_by_role("button", name="Sign in", exact=True).click(timeout=60000)
    expect(page.get_by_role("button", name=f"Signed in: {USER} (admin) — switch user")).to_be_visible(timeout=90000)
    say(f"{size}: signed in; reopening the most recent visit")
    # "Earlier results" lists the visits newest first, the newest selected: Reopen reopens it
    page.get_by_role("button", name="Reopen").click(timeout=60000)
    status = page.locator("[data-testid=status]").first
    expect(status).to_have_attribute("data-stage", "result", timeout=120000)
    say(f"{size}: {status.inner_text()}")
    dismiss_notifications(page)
    open_tab(page, "History")
    expect(page.get_by_text("Wound W1 of patient P-0042")).to_be_visible(timeout=60000)
    folder = page.get_by_text(FOLDER, exact=True).first
    expect(folder).to_be_visible(timeout=60000)
    table = page.locator("table", has_text="re-analysis of").first
    expect(table).to_be_attached(timeout=30000)
    time.sleep(2.0)  # the plots above the folder lay out (their height moves the folder)
    folder.evaluate(SCROLL_TO_TOP)
    time.sleep(1.0)
    for k, t in enumerate(page.locator("table", has_text="re-analysis of").all()):
        print(f"{size}: table {k + 1}: {t.locator('xpath=..').evaluate(TABLE_FIT)}")
        print(t.inner_text())
    dismiss_notifications(page)
    path = out / f"15-history-versions-{size}.png"
    page.screenshot(path=str(path), timeout=90000, animations="disabled")
    say(f"{size}: saved {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "screenshots")
    ap.add_argument("--keep", action="store_true", help="Keep the temporary data folder (its path is printed).")
    ap.add_argument(
        "--data",
        type=Path,
        default=None,
        help="Use this already built data folder (with its account) instead of building one.",
    )
    ap.add_argument("--source", type=Path, default=None, help="Frame source of the server (default: a capture).")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    args.out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="woundview-screens-"))
    say(f"working folder {tmp}")
    server = None
    try:
        if args.data is None:
            data, source = build_store(tmp)
        else:
            data, source = args.data, args.source
        source = args.source or source
        server = Server(data, source, tmp / "server.log")
        link = server.operator_link()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=CHROMIUM,
                timeout=120000,
                args=["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"],
            )
            try:
                for i, (size, vp) in enumerate(SIZES.items()):
                    ctx = browser.new_context(viewport=vp, has_touch=True)
                    ctx.set_default_timeout(60000)
                    try:
                        shoot(ctx.new_page(), link if i == 0 else server.new_link(), size, args.out)
                    finally:
                        ctx.close()
            finally:
                browser.close()
    finally:
        if server is not None:
            server.stop()
            say("server stopped")
        if args.keep:
            say(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
