"""The one rule for patient and wound identifiers, used by the app's fields (inline hint), its Save and the store.

An identifier is 1–64 letters, digits, ``.``, ``_`` or ``-``, starting with a letter or digit: safe in a file
name, a URL and a CSV cell, never mistaken for a command-line option (``-x``) or a hidden file (``.x``).
Surrounding spaces are dropped; a space inside is refused with a hint that says so ("left heel" → use
"left-heel").
"""

from __future__ import annotations

import re

from ..errors import InputError

IDENTIFIER_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
MAX_LENGTH = 64
RULE = "1–64 letters, digits, '.', '_' or '-', starting with a letter or digit"


def identifier_problem(value: str | None) -> str | None:
    """Why ``value`` is not an identifier, in words for the field's inline hint; None when it is one."""
    v = (value or "").strip()
    if not v:
        return "required"
    if len(v) > MAX_LENGTH:
        return f"at most {MAX_LENGTH} characters (this has {len(v)})"
    if any(ch.isspace() for ch in v):
        suggestion = re.sub(r"\s+", "-", v)
        return f"no spaces: use '-' instead, e.g. {suggestion!r}"
    if not v[0].isascii() or not v[0].isalnum():
        return f"start with a letter or digit (not {v[0]!r})"
    bad = sorted({ch for ch in v if not IDENTIFIER_RE.match("a" + ch)})
    if bad:
        return "only letters, digits, '.', '_' or '-' (not " + " ".join(repr(b) for b in bad) + ")"
    return None


def check_identifier(what: str, value: str | None) -> str:
    """``value`` without surrounding spaces when it is an identifier, else :class:`InputError` naming ``what``."""
    problem = identifier_problem(value)
    if problem is not None:
        raise InputError(f"{what}: {problem} — use {RULE} (got {value!r})")
    return (value or "").strip()
