"""The progress callback every long-running stage takes: ``progress(message, fraction)``, fraction in 0..1.

The library logs and never prints; the CLI and the app pass a callback that shows the message (a bar, a status line).
"""

from __future__ import annotations

from collections.abc import Callable

ProgressFn = Callable[[str, float], None]


def no_progress(message: str, fraction: float) -> None:
    """The callback of a caller that shows nothing."""
