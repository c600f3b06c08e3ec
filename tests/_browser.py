"""Browser helpers shared by the browser test and the screenshot scripts."""

from __future__ import annotations


def dismiss_notifications(page) -> None:
    """Close viser's notices (e.g. "Software WebGL rendering detected") so they cover nothing."""
    close = page.locator(".mantine-Notification-closeButton")
    for _ in range(close.count()):
        try:
            close.first.click(timeout=5000)
        except Exception:
            pass
