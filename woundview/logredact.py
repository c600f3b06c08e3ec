"""Log records never carry a link code, a session cookie or what a client typed — at any level, from any logger.

With ``-vv`` the websockets library logs every request line (``GET /?k=CODE``),
every header (``Cookie:``, ``Set-Cookie:``) and every frame's first bytes (a
sign-in keypad press is a frame).  A handler or logger filter sees only some
records (a filter on a logger misses its children's; one on a handler misses
handlers added later, pytest's included), so the redaction is done where every
record is made: :func:`install` wraps the log-record factory, and each record's
message is rewritten once, before any handler formats it.
"""

from __future__ import annotations

import logging
import re
import threading

REDACTED = "<redacted>"

_PATTERNS = [
    # one-time link codes in a URL or request line: /?k=CODE, &k=CODE
    (re.compile(r"([?&]k=)[^\s&#'\"]+"), r"\1" + REDACTED),
    # session cookies by name, wherever they appear (headers, reprs)
    (re.compile(r"(woundview_(?:operator|viewer)=)[^;\s,'\"]+"), r"\1" + REDACTED),
    # whole Cookie / Set-Cookie / Authorization header values
    (re.compile(r"((?:set-)?cookie|authorization)(\s*[:=]\s*)[^\r\n]*", re.IGNORECASE), r"\1\2" + REDACTED),
    # websockets' frame logs ("< BINARY 82 a4 ... [12 bytes]"): a client's frames carry what it typed (PIN keys)
    (re.compile(r"\b(BINARY|TEXT|CONT)\s+(?!\[)[^\r\n]*?(\[\d+ bytes[^\]]*\])"), r"\1 " + REDACTED + r" \2"),
    (re.compile(r"\b(BINARY|TEXT|CONT)\s+(?!\[|" + re.escape(REDACTED) + r")[^\r\n\[]+$"), r"\1 " + REDACTED),
]

_installed = False
_lock = threading.Lock()


def redact(text: str) -> str:
    for pattern, repl in _PATTERNS:
        text = pattern.sub(repl, text)
    return text


def install() -> None:
    """Wrap the record factory once (idempotent); every later record is redacted."""
    global _installed
    with _lock:
        if _installed:
            return
        previous = logging.getLogRecordFactory()

        def factory(*args, **kwargs) -> logging.LogRecord:
            record = previous(*args, **kwargs)
            try:
                message = record.getMessage()
            except Exception:
                return record
            clean = redact(message)
            if clean != message or record.args:
                record.msg, record.args = clean, None
            return record

        logging.setLogRecordFactory(factory)
        _installed = True
