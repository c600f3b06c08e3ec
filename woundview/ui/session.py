"""Who is signed in on which client, and the sign-in's own steps — without viser (:mod:`woundview.ui.app`
draws the dialogs and forwards the presses).

Each browser connection (a viser client id) signs in for itself; its signed-in records
:class:`~woundview.records.Actor` acts for it (saves, exports, the audit log's rows), and a connection that has
not signed in acts as the operator link it came through."""

from __future__ import annotations

import logging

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
