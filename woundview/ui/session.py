"""Who is signed in on which client, and the sign-in's own steps — without viser (:mod:`woundview.ui.app`
draws the dialogs and forwards the presses).

Each browser connection (a viser client id) signs in for itself; its signed-in records
:class:`~woundview.records.Actor` acts for it (saves, exports, the audit log's rows), and a connection that has
not signed in acts as the operator link it came through."""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal

from .records import WRITE_ROLES

log = logging.getLogger(__name__)


#: sign-ins checked at once (each a deliberately slow key derivation) and queued at most, server-wide; one per
#: client at a time (issue 13: a flood of sign-ins stalled every button)
SIGNIN_WORKERS = 2
SIGNIN_QUEUE = 6

#: what the first sign-in's PIN line says at each step of typing the PIN twice
PIN_STEP_TEXT = {
    "again": "Type the same PIN again to confirm it.",
    "mismatch": "The two PINs differ: type the PIN again, then confirm it.",
    "empty": "Type a PIN first.",
}


def pin_confirmation_step(first_pin: list[str], typed: str) -> str:
    """One press of Sign in while the first account's PIN is confirmed: "again" (the first typing, kept in
    ``first_pin``), "confirmed" (the second equals the first) or "mismatch" (it does not; start over)."""
    if not typed:
        return "empty"
    if not first_pin:
        first_pin.append(typed)
        return "again"
    same = first_pin[0] == typed
    first_pin.clear()
    return "confirmed" if same else "mismatch"


def log_failure(future) -> None:
    exc = future.exception()
    if exc is not None:
        log.error("sign-in failed", exc_info=exc)


@dataclass(frozen=True)
class Gate:
    """What a press that needs a signed-in operator does next: ``go`` (as ``actor``, None where there is no
    records store and so nobody to sign in), ``sign_in`` first, or ``refuse`` (``message`` says why)."""

    next: Literal["go", "sign_in", "refuse"]
    message: str = ""
    actor: Any = None


@dataclass(frozen=True)
class SignInOutcome:
    """One checked press of Sign in: ``signed_in`` (as ``actor``; the store's ``message``), ``step`` (the first
    account's PIN was typed once, or twice differently: ``message`` is the PIN line's words and ``confirm`` whether
    the button now confirms), ``refused`` (the store's ``message``) or ``gone`` (the client left meanwhile)."""

    kind: Literal["signed_in", "step", "refused", "gone"]
    message: str = ""
    actor: Any = None
    confirm: bool = False


class ClientSessions:
    """The sign-in state of one server's clients: who is signed in on each (``actors``), whose sign-in is being
    checked (``busy``; one per client, :data:`SIGNIN_QUEUE` for the server) and whose dialog is open (``dialogs``;
    one per client), and the audit rows written as each client's operator.

    ``origin(client_id)`` is the client's address as the audit log records it."""

    def __init__(self, controller: Any, origin: Callable[[int], str]) -> None:
        self.c = controller
        self.origin = origin
        self.actors: dict[int, Any] = {}  # client id → signed-in records Actor
        self.busy: set[int] = set()  # clients whose sign-in is queued or being checked
        self.dialogs: set[int] = set()  # clients with the sign-in dialog open
        self._pool = ThreadPoolExecutor(max_workers=SIGNIN_WORKERS, thread_name_prefix="woundview-signin")

    @property
    def records(self) -> Any:
        return self.c.records

    # -- who acts -----------------------------------------------------------------------------------
    def actor_of(self, cid: int) -> Any | None:
        """The client's signed-in operator, or None."""
        return self.actors.get(cid)

    def acting(self, cid: int) -> Any:
        """The signed-in operator of the client, else the link's role (audited as such)."""
        a = self.actors.get(cid)
        if a is not None:
            return a
        from ..records import Actor

        return Actor(f"operator link (client {cid})", "operator", self.origin(cid))

    def audit(self, cid: int, action: str, **detail) -> None:
        """One row of the records store's audit log, as the client's operator, about the shown wound (nothing
        without a store)."""
        if self.records is not None:
            self.records.log(action, self.acting(cid), wound_id=self.c.wound_id, **detail)

    def gate(self, cid: int, what: str, *, write: bool = True) -> Gate:
        """May the client do ``what`` ("export", "reopen results" …)?  Refused where a store needs a sign-in and
        there is none, or when ``write`` and the account's role only looks (not in :data:`WRITE_ROLES`)."""
        a = self.actors.get(cid)
        if self.records is not None and a is None:
            return Gate("refuse", f"Sign in (Session tab) to {what}.")
        if write and a is not None and a.role not in WRITE_ROLES:
            return Gate("refuse", f"The account {a.username} ({a.role}) may not {what}.")
        return Gate("go", actor=a)

    def save_gate(self, cid: int) -> Gate:
        """Save: refused with nothing to save; with a store and nobody signed in, a sign-in first; refused for an
        account that only looks; else the dialog."""
        if self.c.result is None or self.c.capture is None:
            return Gate("refuse", "Nothing to save: capture first.")
        if self.records is not None and self.actors.get(cid) is None:
            return Gate("sign_in")
        return self.gate(cid, "save results")

    # -- signing in ---------------------------------------------------------------------------------
    def open_dialog(self, cid: int) -> str | None:
        """The client may open the sign-in dialog: None, or why not (one dialog per client: a second press opens
        nothing and says nothing, ``""``)."""
        if self.records is None:
            return "There is no records store to sign in to."
        if cid in self.dialogs:
            return ""
        self.dialogs.add(cid)
        return None

    def close_dialog(self, cid: int) -> None:
        self.dialogs.discard(cid)

    def first_account(self) -> bool:
        """No operator account exists yet: this sign-in creates the first (an admin), its PIN typed twice."""
        return not self.records.has_operators()

    def submit(self, cid: int, job: Callable[[], Any]) -> Literal["queued", "already", "full"]:
        """Check a client's sign-in on the sign-in threads.  A bounded queue: one sign-in per client at a time
        (``already``: the press does nothing), a few for the whole server (``full``: try again), each checked on
        its own thread (the key derivation is slow on purpose), so a flood of presses neither queues work nor
        holds up other clients' buttons."""
        if cid in self.busy:
            return "already"
        if len(self.busy) >= SIGNIN_QUEUE:
            return "full"
        self.busy.add(cid)
        self._pool.submit(job).add_done_callback(log_failure)
        return "queued"

    def check(self, cid: int, name: str, pin: str, origin: str, *, first: bool, first_pin: list[str]) -> SignInOutcome:
        """One press of Sign in, checked (on a sign-in thread: :meth:`submit`).  While the first account is made
        (``first``, and still no account) its PIN is confirmed first (:func:`pin_confirmation_step`, with
        ``first_pin`` the first typing); then the store decides.  Signed in, the client's operator is the actor."""
        if first and not self.records.has_operators():
            step = pin_confirmation_step(first_pin, pin)
            if step != "confirmed":
                self.busy.discard(cid)
                return SignInOutcome("step", PIN_STEP_TEXT[step], confirm=step == "again")
        try:
            actor, msg = self.records.sign_in(name, pin, origin)
        except Exception as exc:
            actor, msg = None, str(exc)
        finally:
            self.busy.discard(cid)
        if actor is None:
            return SignInOutcome("refused", msg)
        if cid not in self.dialogs:  # the client left meanwhile
            return SignInOutcome("gone", msg)
        self.dialogs.discard(cid)
        self.actors[cid] = actor
        return SignInOutcome("signed_in", msg, actor)

    def forget(self, cid: int) -> None:
        """The client left: its sign-in and dialog go with it."""
        self.actors.pop(cid, None)
        self.dialogs.discard(cid)
