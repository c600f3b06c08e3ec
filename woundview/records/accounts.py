"""Operator secrets (passwords or PINs) hashed with scrypt, a standard memory-hard KDF (RFC 7914).

Stored as ``scrypt$<log2 N>$<r>$<p>$<salt b64>$<hash b64>`` so the cost can be
raised later without breaking old hashes.  N = 2^15, r = 8 needs 32 MiB and
about 0.1 s on one core here: slow for a guesser, fine for a login.  A PIN is
short, so the app must also limit attempts (``security.md``: back off after
repeated failures); the KDF alone does not protect a 4-digit PIN.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets

from ..errors import InputError

ROLES = ("admin", "clinician", "operator", "viewer")
_LOG2_N, _R, _P, _DKLEN = 15, 8, 1, 32


def hash_secret(secret: str, *, log2_n: int = _LOG2_N) -> str:
    if not isinstance(secret, str) or len(secret) < 4:
        raise InputError("operator secret: expected a password or PIN of at least 4 characters")
    salt = secrets.token_bytes(16)
    dk = hashlib.scrypt(secret.encode(), salt=salt, n=1 << log2_n, r=_R, p=_P, dklen=_DKLEN, maxmem=256 * 1024 * 1024)
    b64 = lambda b: base64.b64encode(b).decode()  # noqa: E731
    return f"scrypt${log2_n}${_R}${_P}${b64(salt)}${b64(dk)}"


def verify_secret(secret: str, stored: str) -> bool:
    try:
        kind, log2_n, r, p, salt, dk = stored.split("$")
        if kind != "scrypt":
            return False
        salt_b, dk_b = base64.b64decode(salt), base64.b64decode(dk)
        got = hashlib.scrypt(
            secret.encode(),
            salt=salt_b,
            n=1 << int(log2_n),
            r=int(r),
            p=int(p),
            dklen=len(dk_b),
            maxmem=256 * 1024 * 1024,
        )
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got, dk_b)
