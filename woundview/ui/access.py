"""Who may reach the app: single-use links, session cookies, Origin check — decided at the handshake.

viser has no access control of its own and streams the whole scene as soon
as a websocket opens (``../shared/docs/security.md``), so every HTTP request
and every websocket upgrade is decided here *before* viser sees it:

* a link ``/?k=CODE`` carries a one-time code with a time to live; redeeming it
  answers ``302 → /`` with ``Set-Cookie: NAME=SESSION; HttpOnly; Secure;
  SameSite=Strict`` (``Secure`` cookies are accepted on ``http://127.0.0.1``:
  browsers treat loopback as a secure context);
* every other request needs that cookie (else ``401``); a websocket upgrade
  also needs an ``Origin`` that is this server's own (or one allowed for a
  reverse proxy), else ``403``;
* sessions expire when idle and after a maximum age, their number is capped,
  and an address that keeps presenting bad codes is refused for a while (``429``).

This module knows nothing of viser: :meth:`AccessGate.decide` takes plain
method/path/headers and returns a :class:`Decision`; :mod:`woundview.ui.gated`
plugs it into the websockets server that viser runs.  One gate per role
(operator, viewer) with its own cookie name and its own sessions: a cookie
is sent to every port of a host, so each server must only know its own.
"""

from __future__ import annotations

import hashlib
import hmac
import html
import logging
import secrets
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from http.cookies import CookieError, SimpleCookie
from typing import Literal
from urllib.parse import parse_qs, urlsplit

log = logging.getLogger(__name__)

Role = Literal["operator", "viewer"]


@dataclass(frozen=True)
class AccessConfig:
    """Limits of the access gate (seconds, counts)."""

    #: how long a link stays redeemable
    link_ttl_s: float = 15 * 60
    #: a session with no request and no message from its browser for this long is closed
    #: (an open page that nobody touches counts as idle: the tablet may have been left behind)
    idle_s: float = 30 * 60
    #: a session ends this long after its link was redeemed, active or not
    max_age_s: float = 12 * 3600
    #: live sessions per role; redeeming a link beyond this is refused (503)
    max_sessions: int = 4
    #: open websockets per role
    max_connections: int = 8
    #: bad codes from one address within ``failure_window_s`` before it is refused for ``lockout_s``
    max_failures: int = 5
    failure_window_s: float = 60.0
    lockout_s: float = 60.0
    #: extra origins accepted on websocket upgrades (a TLS reverse proxy's public origin, e.g. https://wounds.example)
    allowed_origins: tuple[str, ...] = ()
    #: connections not yet let through the gate (TCP accepted, request not decided), per address and in all;
    #: beyond, a new one is closed at once (slow half-open sockets must not use up the open-file limit)
    max_pending_per_address: int = 16
    max_pending: int = 256
    #: a connection must send its request within this (seconds), else it is closed
    open_timeout_s: float = 5.0


@dataclass
class Session:
    id_hash: bytes
    role: Role
    created_s: float
    last_seen_s: float
    remote: str
    connections: set = field(default_factory=set)

    @property
    def label(self) -> str:
        return self.id_hash.hex()[:8]


@dataclass
class Decision:
    """What to answer a request: ``status`` 0 lets it through (to viser)."""

    status: int
    reason: str = ""
    headers: dict[str, str] = field(default_factory=dict)
    body: bytes = b""
    session: Session | None = None

    @property
    def allowed(self) -> bool:
        return self.status == 0


def _h(secret: str) -> bytes:
    return hashlib.sha256(secret.encode()).digest()


_PAGE = """<!doctype html><html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1"><title>woundview — {title}</title>
<style>body{{font-family:system-ui,sans-serif;font-size:1.25rem;max-width:36rem;margin:3rem auto;padding:0 1rem}}</style>
</head><body><h1>{title}</h1><p>{text}</p></body></html>"""


def _page(title: str, text: str) -> bytes:
    return _PAGE.format(title=html.escape(title), text=html.escape(text)).encode()


class AccessGate:
    """Links, sessions and the handshake decision for one role on one server.

    Thread-safe: codes are issued from the UI's threads while the websockets
    event loop decides requests.  ``clock`` is injectable for tests.
    """

    def __init__(
        self,
        role: Role,
        *,
        secure_transport: bool,
        config: AccessConfig = AccessConfig(),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if role not in ("operator", "viewer"):
            raise ValueError(f"role: expected 'operator' or 'viewer', got {role!r}")
        self.role: Role = role
        self.config = config
        self.secure_transport = secure_transport
        self.cookie_name = f"woundview_{role}"
        self._clock = clock
        self._lock = threading.RLock()
        self._codes: dict[bytes, float] = {}  # sha256(code) → expiry time
        #: codes no longer valid, kept so a refusal can say why: sha256(code) → "used" or "expired" (bounded)
        self._spent: dict[bytes, str] = {}
        self._sessions: dict[bytes, Session] = {}  # sha256(session id) → session
        self._failures: dict[str, list[float]] = {}
        self._locked_until: dict[str, float] = {}
        self.base_url = ""  # set by the server once it knows its address

    # -- links ------------------------------------------------------------------------------------
    def issue_code(self, ttl_s: float | None = None) -> str:
        code = secrets.token_urlsafe(24)
        with self._lock:
            now = self._clock()
            self._prune_codes(now)
            self._codes[_h(code)] = now + (self.config.link_ttl_s if ttl_s is None else ttl_s)
        log.info("%s link issued (valid %.0f min)", self.role, (ttl_s or self.config.link_ttl_s) / 60)
        return code

    def issue_link(self, ttl_s: float | None = None) -> str:
        if not self.base_url:
            raise RuntimeError("the server address is not known yet (base_url unset)")
        return f"{self.base_url}/?k={self.issue_code(ttl_s)}"

    #: spent codes remembered for the refusal's wording (a few hundred bytes each at most)
    SPENT_KEPT = 1024

    def _prune_codes(self, now: float) -> None:
        for h, exp in list(self._codes.items()):
            if exp <= now:
                del self._codes[h]
                self._spend(h, "expired")

    def _spend(self, h: bytes, why: str) -> None:
        self._spent[h] = why
        while len(self._spent) > self.SPENT_KEPT:
            del self._spent[next(iter(self._spent))]

    def _redeem(self, code: str) -> bool:
        """Consume ``code`` if it is pending and unexpired (constant-time comparison of hashes)."""
        return self._redeem_why(code) is None

    def _redeem_why(self, code: str) -> str | None:
        """Consume ``code``; None when it was valid, else why not: "used", "expired" or "unknown"."""
        presented = _h(code)
        with self._lock:
            now = self._clock()
            self._prune_codes(now)
            hit = None
            for h in self._codes:
                if hmac.compare_digest(h, presented):
                    hit = h
            if hit is None:
                why = None
                for h, w in self._spent.items():
                    if hmac.compare_digest(h, presented):
                        why = w
                return why or "unknown"
            del self._codes[hit]
            self._spend(hit, "used")
            return None

    def refusal_text(self, why: str) -> str:
        """What a refused link's page says: which of expired, already used or unknown it was."""
        minutes = self.config.link_ttl_s / 60
        if why == "expired":
            return (
                f"This link has expired: a link is valid for {minutes:.0f} minutes after it is made. "
                "Ask for a new link."
            )
        if why == "used":
            return "This link was already used: each link works once, on one device. Ask for a new link."
        return "This link is not valid (it may have been ended, or mistyped). Ask for a new link."

    # -- sessions ---------------------------------------------------------------------------------
    def _expired(self, s: Session, now: float) -> bool:
        return now - s.created_s > self.config.max_age_s or now - s.last_seen_s > self.config.idle_s

    def live_sessions(self) -> list[Session]:
        with self._lock:
            now = self._clock()
            self._sessions = {k: s for k, s in self._sessions.items() if not self._expired(s, now)}
            return list(self._sessions.values())

    def session_expired(self, s: Session) -> bool:
        """True once a session is over: expired (idle or too old) or revoked."""
        with self._lock:
            return s.id_hash not in self._sessions or self._expired(s, self._clock())

    def touch(self, s: Session) -> None:
        s.last_seen_s = self._clock()

    def revoke_all(self) -> int:
        with self._lock:
            n = len(self._sessions)
            self._sessions.clear()
            self._codes.clear()
        log.info("%s: %d session(s) and every pending link revoked", self.role, n)
        return n

    def attach(self, s: Session, connection: object) -> None:
        with self._lock:
            s.connections.add(connection)
            self.touch(s)

    def detach(self, s: Session, connection: object) -> None:
        # No touch: a socket closed for idleness must not refresh the session it closed (the page's
        # automatic reconnect would be let in again, issue 13).
        with self._lock:
            s.connections.discard(connection)

    def open_connections(self) -> int:
        with self._lock:
            return sum(len(s.connections) for s in self._sessions.values())

    # -- failures ---------------------------------------------------------------------------------
    def _fail(self, remote: str) -> None:
        with self._lock:
            now = self._clock()
            recent = [t for t in self._failures.get(remote, []) if now - t < self.config.failure_window_s]
            recent.append(now)
            self._failures[remote] = recent
            if len(recent) >= self.config.max_failures:
                self._locked_until[remote] = now + self.config.lockout_s
                self._failures[remote] = []
                log.warning(
                    "%s: %s presented %d bad links or cookies; refused for %.0f s",
                    self.role,
                    remote,
                    len(recent),
                    self.config.lockout_s,
                )

    def _is_locked(self, remote: str) -> bool:
        with self._lock:
            until = self._locked_until.get(remote)
            if until is None:
                return False
            if self._clock() >= until:
                del self._locked_until[remote]
                return False
            return True

    # -- the decision -----------------------------------------------------------------------------
    def cookie_header(self, session_id: str) -> str:
        # Secure even on loopback http: browsers accept it there (a secure context), and it can
        # never leak over plain http to another host.
        return (
            f"{self.cookie_name}={session_id}; HttpOnly; Secure; SameSite=Strict; Path=/; "
            f"Max-Age={int(self.config.max_age_s)}"
        )

    def own_origins(self, host_header: str) -> set[str]:
        scheme = "https" if self.secure_transport else "http"
        out = {o.rstrip("/").lower() for o in self.config.allowed_origins}
        if host_header:
            out.add(f"{scheme}://{host_header}".lower())
        return out

    def _too_many(self) -> Decision:
        return Decision(
            429,
            "Too Many Requests",
            {"Retry-After": str(int(self.config.lockout_s))},
            _page("Too many attempts", "Too many invalid links from this device. Wait a minute, then use a new link."),
        )

    def decide(self, method: str, target: str, headers: Mapping[str, str], remote: str) -> Decision:
        """Decide one HTTP request or websocket upgrade.  ``headers`` is case-insensitive (websockets' Headers).

        The lock-out of an address that presented bad links refuses links from it, never a valid session
        cookie: behind the clinic's reverse proxy (every user one address) an outsider's bad links can delay
        a new link by ``lockout_s``, but they end or refuse no session that is in."""
        is_ws = headers.get("Upgrade", "").lower() == "websocket"
        parts = urlsplit(target)
        query = parse_qs(parts.query)
        if "k" in query and not is_ws:
            if self._is_locked(remote):  # the code is not even looked at (nor used up)
                return self._too_many()
            code = query["k"][0]
            why = self._redeem_why(code) if method == "GET" else "unknown"
            if why is not None:
                self._fail(remote)
                return Decision(401, "Unauthorized", body=_page("Link not valid", self.refusal_text(why)))
            with self._lock:
                if len(self.live_sessions()) >= self.config.max_sessions:
                    return Decision(
                        503,
                        "Service Unavailable",
                        body=_page(
                            "Too many sessions",
                            f"At most {self.config.max_sessions} {self.role} sessions "
                            "can be open at once. Close one, then use a new link.",
                        ),
                    )
                sid = secrets.token_urlsafe(32)
                now = self._clock()
                s = Session(_h(sid), self.role, now, now, remote)
                self._sessions[s.id_hash] = s
            log.info("%s session %s opened from %s", self.role, s.label, remote)
            return Decision(
                302,
                "Found",
                {"Location": parts.path or "/", "Set-Cookie": self.cookie_header(sid), "Cache-Control": "no-store"},
                session=s,
            )
        s = self._session_from_cookie(headers.get("Cookie", ""))
        if s is None:
            if self._is_locked(remote):
                return self._too_many()
            return Decision(
                401,
                "Unauthorized",
                body=_page("Sign-in needed", "Open this app with the link (or QR code) shown by woundview."),
            )
        if is_ws:
            # Cross-site websocket hijacking: a page elsewhere cannot open a socket with our cookie.
            origin = headers.get("Origin", "").rstrip("/").lower()
            if origin not in self.own_origins(headers.get("Host", "")):
                log.warning("%s: websocket from %s with foreign Origin %r refused", self.role, remote, origin)
                return Decision(403, "Forbidden", body=_page("Forbidden", "This page may not connect here."))
        if is_ws and self.open_connections() >= self.config.max_connections:
            return Decision(503, "Service Unavailable", body=_page("Busy", "Too many open connections."))
        self.touch(s)
        return Decision(0, session=s)

    def _session_from_cookie(self, cookie_header: str) -> Session | None:
        if not cookie_header:
            return None
        try:
            jar = SimpleCookie()
            jar.load(cookie_header)
        except CookieError:
            return None
        morsel = jar.get(self.cookie_name)
        if morsel is None:
            return None
        presented = _h(morsel.value)
        with self._lock:
            now = self._clock()
            for h, s in list(self._sessions.items()):
                if hmac.compare_digest(h, presented):
                    if self._expired(s, now):
                        del self._sessions[h]
                        log.info("%s session %s expired", self.role, s.label)
                        return None
                    return s
        return None
