"""Operators' accounts and signing in: creating, listing, disabling and unlocking accounts, and the login
policy (back-off, a cap per window, lock-out), kept in the audit log so that it holds for every connection.

:class:`OperatorsMixin` is one part of :class:`woundview.records.store.Store`; it relies on these members of
the store: ``_read()``, ``_write()``, ``_dicts()``, ``_audit()``, ``log_action()``, ``_now()``.
"""

from __future__ import annotations

import logging
import secrets
import threading
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from ..errors import InputError, StoreError
from . import accounts
from . import models as m
from .base import Actor, _utcnow

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoginPolicy:
    """Sign-in limits per account, whatever the connection (issue 13; a 4-digit PIN has 10,000 values).

    After ``backoff_after`` failures each further attempt waits ``base_delay_s`` × 2^(n − backoff_after)
    (at most ``window_s``) after the last one; at most ``max_in_window`` failures are answered in any
    ``window_s``; ``lock_after`` failures lock the account until ``woundview users unlock NAME``."""

    backoff_after: int = 5
    base_delay_s: float = 15.0
    window_s: float = 15 * 60.0
    max_in_window: int = 10
    lock_after: int = 30

    def state(self, failures_newest_first: list[datetime], now: datetime) -> LoginState:
        n = len(failures_newest_first)
        if n >= self.lock_after:
            return LoginState(n, True, 0.0)
        wait = 0.0
        if n >= self.backoff_after:
            delay = min(self.window_s, self.base_delay_s * 2 ** (n - self.backoff_after))
            wait = max(wait, delay - (now - failures_newest_first[0]).total_seconds())
        in_window = [t for t in failures_newest_first if (now - t).total_seconds() < self.window_s]
        if len(in_window) >= self.max_in_window:
            oldest = in_window[self.max_in_window - 1]
            wait = max(wait, self.window_s - (now - oldest).total_seconds())
        return LoginState(n, False, max(0.0, wait))


@dataclass(frozen=True)
class LoginState:
    failures: int  # since the last success or unlock
    locked: bool
    wait_s: float  # 0: the next attempt is answered


@dataclass(frozen=True)
class SignInResult:
    actor: Actor | None
    state: LoginState


LOGIN_POLICY = LoginPolicy()
_ACCOUNT_LOCKS: dict[str, Any] = {}
_ACCOUNT_LOCKS_GUARD = threading.Lock()
_DUMMY_HASH: list[str] = []


def _account_lock(username: str):
    with _ACCOUNT_LOCKS_GUARD:
        if len(_ACCOUNT_LOCKS) > 10_000:  # names an attacker made up: forget the idle ones
            for k in [k for k, v in _ACCOUNT_LOCKS.items() if not v.locked()]:
                del _ACCOUNT_LOCKS[k]
        return _ACCOUNT_LOCKS.setdefault(username, threading.Lock())


def _dummy_hash() -> str:
    """A hash of a random secret, checked for names that are not accounts (so they take as long)."""
    with _ACCOUNT_LOCKS_GUARD:
        if not _DUMMY_HASH:
            _DUMMY_HASH.append(accounts.hash_secret(secrets.token_urlsafe(16)))
        return _DUMMY_HASH[0]


class OperatorsMixin:
    """Accounts and sign-in."""

    # -- accounts -------------------------------------------------------------------------------
    def create_operator(
        self, username: str, secret: str, role: str, *, display_name: str | None = None, actor: Actor | None = None
    ) -> int:
        if role not in accounts.ROLES:
            raise InputError(f"role {role!r}: expected one of {accounts.ROLES}")
        if not username or len(username) > 80:
            raise InputError("user name: expected 1–80 characters")
        h = accounts.hash_secret(secret)
        with self._write() as conn:
            if conn.execute(sa.select(m.operators.c.id).where(m.operators.c.username == username)).first():
                raise StoreError(f"operator {username!r}: already exists")
            oid = conn.execute(
                m.operators.insert().values(
                    username=username,
                    display_name=display_name,
                    role=role,
                    secret_hash=h,
                    created_at=_utcnow(),
                    disabled=False,
                )
            ).inserted_primary_key[0]
            self._audit(conn, "create_operator", actor, operator=username, operator_role=role)
        return int(oid)

    def operators(self) -> list[dict[str, Any]]:
        """Every account, by user name: ``username, display_name, role, created_at, disabled`` (never the hash)."""
        c = m.operators.c
        q = sa.select(c.username, c.display_name, c.role, c.created_at, c.disabled).order_by(c.username)
        return self._dicts(q)

    def disable_operator(self, username: str, *, actor: Actor | None = None) -> bool:
        """Stop ``username`` signing in (the row and its audit trail stay); audited.

        → True when it was disabled now, False when it already was.
        """
        with self._write() as conn:
            r = conn.execute(
                sa.select(m.operators.c.id, m.operators.c.disabled).where(m.operators.c.username == username)
            ).first()
            if r is None:
                raise StoreError(f"operator {username!r}: not in the store")
            if r.disabled:
                return False
            conn.execute(m.operators.update().where(m.operators.c.id == r.id).values(disabled=True))
            self._audit(conn, "disable_operator", actor, operator=username)
        return True

    def authenticate(self, username: str, secret: str, *, origin: str = "local") -> Actor | None:
        """The operator's :class:`Actor` when the secret matches, else None; every outcome is audited.

        A refused attempt (the account in back-off or locked, :meth:`login_state`) is not checked at all;
        see :meth:`sign_in` for the reason and the time to wait."""
        return self.sign_in(username, secret, origin=origin).actor

    def login_state(self, username: str) -> LoginState:
        """How ``username``'s sign-in stands: failures since its last success or unlock, locked, seconds to wait.

        Kept in the audit log (``login_failed`` rows since the last ``login`` or ``unlock_operator``), so
        it holds for every connection, every station on a shared database, and across restarts; names
        that are not accounts are counted the same way (an unknown name is answered like a known one)."""
        a = m.audit_log.c
        reset = sa.or_(
            sa.and_(a.action == "login", a.actor == username),
            sa.and_(a.action == "unlock_operator", a.detail["operator"].as_string() == username),
        )
        with self._read() as conn:
            last = conn.execute(sa.select(sa.func.max(a.id)).where(reset)).scalar()
            q = (
                sa.select(a.at)
                .where(a.action == "login_failed", a.actor == username)
                .order_by(a.id.desc())
                .limit(LOGIN_POLICY.lock_after)
            )
            if last is not None:
                q = q.where(a.id > last)
            times = [r[0] for r in conn.execute(q).all()]
        return LOGIN_POLICY.state(times, self._now())

    def sign_in(self, username: str, secret: str, *, origin: str = "local") -> SignInResult:
        """Check ``secret`` for ``username`` under the login policy (``LOGIN_POLICY``); audited either way.

        Attempts for one account are taken one at a time in this process, so any number of connections
        together get no more answered guesses than one.  An unknown or disabled name costs the same key
        derivation as a known one (its answer takes as long)."""
        with _account_lock(username):
            st = self.login_state(username)
            if st.locked or st.wait_s > 0:
                self.log_action(
                    "login_refused",
                    actor=Actor(username, "none", origin),
                    locked=st.locked,
                    failures=st.failures,
                    wait_s=round(st.wait_s),
                )
                return SignInResult(None, st)
            with self._read() as conn:
                r = conn.execute(sa.select(m.operators).where(m.operators.c.username == username)).mappings().first()
            stored = r["secret_hash"] if r is not None else _dummy_hash()
            good = accounts.verify_secret(secret, stored)
            ok = r is not None and not r["disabled"] and good
            actor = Actor(username, r["role"] if ok else "none", origin)
            with self._write() as conn:
                self._audit(conn, "login" if ok else "login_failed", actor)
                if not ok and st.failures + 1 == LOGIN_POLICY.lock_after:
                    self._audit(
                        conn, "account_locked", Actor(username, "none", origin), failures=LOGIN_POLICY.lock_after
                    )
            if ok:
                return SignInResult(actor, LoginState(0, False, 0.0))
            after = self.login_state(username)
            if after.locked:
                log.warning(
                    "sign-in: account %r locked after %d failed attempts (last from %s)",
                    username,
                    after.failures,
                    origin,
                )
            return SignInResult(None, after)

    def unlock_operator(self, username: str, *, actor: Actor | None = None) -> bool:
        """End ``username``'s lock-out or back-off (its failure count starts again); audited.

        → True when it was locked or backing off, False when there was nothing to unlock."""
        with self._read() as conn:
            if conn.execute(sa.select(m.operators.c.id).where(m.operators.c.username == username)).first() is None:
                raise StoreError(f"operator {username!r}: not in the store")
        st = self.login_state(username)
        with self._write() as conn:
            self._audit(conn, "unlock_operator", actor, operator=username, failures=st.failures)
        return st.failures > 0
