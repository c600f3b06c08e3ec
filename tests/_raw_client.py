"""A raw websocket client of the app for the security tests: what an attacker holding a link can do, no browser.

It redeems a link, opens the websocket with the page's Origin, sends a camera
message (viser lets a client's presses through only after its first one),
decodes what the server streams (zstd-framed msgpack batches) and keeps every
GUI element it was sent by uuid — label, props, value, whether it was removed
— and every notification, so a test can press buttons by label, set values,
forge fields, and read what this client was shown.  Every wait is bounded.
"""

from __future__ import annotations

import http.client
import time
from typing import Any

import msgspec


def subprotocols() -> list[str]:
    import viser

    return [f"viser-v{viser.__version__}"]


def http_get(port: int, path: str, headers: dict | None = None, timeout: float = 10.0):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)
    c.request("GET", path, headers=headers or {})
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, {k.lower(): v for k, v in r.getheaders()}, body


def redeem(gate, port: int) -> str:
    """A fresh session cookie (``name=value``) from a new link of ``gate``."""
    code = gate.issue_link().split("k=", 1)[1]
    status, headers, _ = http_get(port, f"/?k={code}")
    assert status == 302, status
    return headers["set-cookie"].split(";", 1)[0]


class RawClient:
    def __init__(self, port: int, cookie: str, *, camera: bool = True, timeout: float = 10.0) -> None:
        import zstandard
        from websockets.sync.client import connect

        self.port = port
        self.ws = connect(
            f"ws://127.0.0.1:{port}",
            additional_headers={"Cookie": cookie, "Origin": f"http://127.0.0.1:{port}"},
            subprotocols=subprotocols(),
            max_size=None,
            open_timeout=timeout,
            close_timeout=0.5,
        )
        self._dec = zstandard.ZstdDecompressor()
        self.gui: dict[str, dict] = {}  # uuid → {"type", "label", "props", "value", "removed", "container"}
        self.notifications: list[dict] = []
        self.modals: dict[str, dict] = {}
        self.closed = False
        self.received = 0
        if camera:
            self.send_camera()

    # -- sending ------------------------------------------------------------------------------------
    def send(self, message) -> None:
        self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def send_camera(self) -> None:
        import viser._messages as m

        self.send(
            m.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0),
                position=(0.0, -0.12, 0.1),
                fov=0.87,
                near=0.01,
                far=100.0,
                image_height=800,
                image_width=600,
                look_at=(0.0, 0.3, 0.0),
                up_direction=(0.0, 0.0, 1.0),
            )
        )

    def update(self, uuid: str, **updates: Any) -> None:
        import viser._messages as m

        self.send(m.GuiUpdateMessage(uuid=uuid, updates=updates))

    def press(self, label: str, *, value: Any = True) -> str:
        uuid = self.uuid(label)
        self.update(uuid, value=value)
        return uuid

    # -- receiving ----------------------------------------------------------------------------------
    def pump(self, seconds: float = 0.5, *, until=None) -> bool:
        """Read for up to ``seconds`` (or until ``until(self)`` is true); False if it never became true."""
        from websockets.exceptions import ConnectionClosed

        t_end = time.monotonic() + seconds
        while True:
            if until is not None and until(self):
                return True
            left = t_end - time.monotonic()
            if left <= 0 or self.closed:
                return until is None
            try:
                raw = self.ws.recv(timeout=left)
            except TimeoutError:
                continue
            except ConnectionClosed:
                self.closed = True
                continue
            self._take(raw)

    def _take(self, raw: bytes) -> None:
        size = int.from_bytes(raw[:8], "little")
        csize = int.from_bytes(raw[8:16], "little")
        inner = msgspec.msgpack.decode(self._dec.decompress(raw[16 : 16 + csize], max_output_size=size))
        for msg in inner["messages"]:
            self.received += 1
            t = msg.get("type")
            if isinstance(t, str) and t.startswith("Gui") and "props" in msg and "uuid" in msg:
                props = msg.get("props") or {}
                self.gui[msg["uuid"]] = {
                    "type": t,
                    "label": props.get("label"),
                    "props": props,
                    "value": msg.get("value"),
                    "removed": False,
                    "container": msg.get("container_uuid"),
                }
            elif t == "GuiUpdateMessage":
                g = self.gui.get(msg["uuid"])
                if g is not None:
                    for k, v in msg["updates"].items():
                        if k == "value":
                            g["value"] = v
                        else:
                            g["props"][k] = v
                            if k == "label":
                                g["label"] = v
            elif t == "GuiRemoveMessage":
                g = self.gui.get(msg["uuid"])
                if g is not None:
                    g["removed"] = True
            elif t == "GuiModalMessage":
                self.modals[msg["uuid"]] = {"title": msg.get("title"), "open": True}
            elif t == "GuiCloseModalMessage":
                if msg["uuid"] in self.modals:
                    self.modals[msg["uuid"]]["open"] = False
            elif t in ("NotificationShowMessage", "NotificationUpdateMessage"):
                self.notifications.append(msg["props"])

    # -- reading ------------------------------------------------------------------------------------
    def live(self) -> list[dict]:
        return [g for g in self.gui.values() if not g["removed"]]

    def uuids(self, label: str) -> list[str]:
        return [u for u, g in self.gui.items() if not g["removed"] and g["label"] == label]

    def uuid(self, label: str) -> str:
        found = self.uuids(label)
        assert found, f"no GUI element labelled {label!r} was sent to this client"
        return found[-1]

    def has(self, label: str) -> bool:
        return bool(self.uuids(label))

    def texts(self) -> str:
        """Every live markdown/html content and label sent to this client, one string (to scan for leaks)."""
        out = []
        for g in self.live():
            p = g["props"]
            for k in ("content", "_markdown", "label", "options", "hint"):
                if p.get(k):
                    out.append(str(p[k]))
            if isinstance(g["value"], str):
                out.append(g["value"])
        return "\n".join(out)

    def notes(self) -> str:
        return "\n".join(f"{n.get('title')}: {n.get('body')}" for n in self.notifications)

    def close(self) -> None:
        try:
            self.ws.close()
        except Exception:
            pass

    def __enter__(self) -> RawClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def sign_in(client: RawClient, name: str, pin: str, *, wait_s: float = 20.0) -> str:
    """Type ``name`` and ``pin`` in the sign-in dialog (opened first if it is not open), press Sign in;
    → what the client was told (the notification, or the dialog's answer)."""
    n0 = len(client.notifications)

    def dialog_ready(c: RawClient) -> bool:  # the server sends the dialog's parts one message at a time
        live = [g for g in c.gui.values() if not g["removed"]]
        digits = set().union(
            *(set(g["props"].get("options", ())) for g in live if g["type"] == "GuiButtonGroupMessage")
        )
        return (
            c.has("Operator name")
            and c.has("Sign in")
            and set("0123456789") <= digits
            and any(text_of(g).startswith("PIN:") for g in live)
        )

    if not client.has("Operator name"):
        client.press("Sign in…")
    assert client.pump(wait_s, until=dialog_ready), "the sign-in dialog did not open (or not whole)"
    name_uuid, ok = client.uuid("Operator name"), client.uuid("Sign in")
    md = next(u for u, g in reversed(list(client.gui.items())) if not g["removed"] and text_of(g).startswith("PIN:"))
    keypad = set("0123456789") | {"⌫", "C"}
    groups = [
        u
        for u, g in client.gui.items()
        if not g["removed"] and g["type"] == "GuiButtonGroupMessage" and set(g["props"].get("options", ())) <= keypad
    ]
    client.update(name_uuid, value=name)
    for i, d in enumerate(pin):
        g = next(u for u in groups if d in client.gui[u]["props"]["options"])
        client.update(g, value=d)
        # one key at a time: the server runs each press on a thread of its own, in any order
        assert client.pump(wait_s, until=lambda c, n=i + 1: text_of(c.gui[md]).count("•") == n), text_of(client.gui[md])
    client.update(ok, value=True)

    def answered(c: RawClient) -> bool:
        return len(c.notifications) > n0 or "**" in text_of(c.gui[md]) or c.gui[md]["removed"]

    client.pump(wait_s, until=answered)
    if client.gui[md]["removed"]:  # the dialog closed: signed in, said in a notification
        client.pump(wait_s, until=lambda c: len(c.notifications) > n0)
    if len(client.notifications) > n0:
        return client.notifications[-1].get("body", "")
    return text_of(client.gui[md])


def text_of(g: dict) -> str:
    """A markdown's or html's shown text."""
    p = g["props"]
    return str(p.get("_markdown") or p.get("content") or "")
