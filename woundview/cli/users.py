"""``woundview users add|list|disable|unlock``: the operator accounts of the records store, without code.

The PIN or password is read from a hidden prompt (asked twice), or with
``--pin-stdin`` as the first line of stdin (for scripts); it never appears on
the command line, where other users of the machine could see it.  Every change
is written to the store's audit log as the local user who ran the command.

Exit codes: 0 done; 1 the store cannot be opened, the name exists or is unknown;
2 bad usage (a name or PIN the store does not accept).
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ..records.accounts import ROLES
from ._common import cli_actor, open_cli_store, user_errors
from ._common import store_options as _store_options

#: what the app's sign-in keypad can type (digits, at most 12): a longer or non-digit secret signs in only elsewhere
KEYPAD_DIGITS = 12


def _usage(message: str) -> None:
    click.echo(f"error: {message}", err=True)
    sys.exit(2)


def _actor():
    return cli_actor("users")


def _open(data_dir: Path | None, database_url: str | None, *, create: bool):
    return open_cli_store(data_dir, database_url, actor=_actor(), create=create)


def check_username(name: str) -> str | None:
    """Why the app could not sign ``name`` in (it strips what is typed), or None when it can."""
    if not name or not name.strip():
        return "user name: empty"
    if name != name.strip():
        return f"user name {name!r}: no spaces at the start or end (the app's sign-in strips them)"
    if len(name) > 80:
        return f"user name: {len(name)} characters, at most 80"
    if any(not ch.isprintable() for ch in name):
        return f"user name {name!r}: no control characters"
    return None


def check_secret(secret: str) -> str | None:
    """Why the app's sign-in could not take ``secret`` (the store's own rules, such as its minimum length, are
    checked by the store), or None."""
    if secret != secret.strip():
        return "PIN: no spaces at the start or end (the app's sign-in strips them)"
    return None


@click.group("users")
def users() -> None:
    """Operator accounts of the records store: add, list, disable, unlock.

    The app's sign-in takes these accounts; with none in the store, the first
    sign-in in the app creates an admin instead.
    """


@users.command("add")
@click.argument("name")
@click.option(
    "--role",
    type=click.Choice(ROLES),
    default="operator",
    show_default=True,
    help="admin: also adds accounts in the app; clinician/operator: capture, correct, save, export; "
    "viewer: looks only.",
)
@click.option("--display-name", default=None, metavar="TEXT", help="Full name shown beside the user name.")
@click.option(
    "--pin-stdin",
    is_flag=True,
    help="Read the PIN or password from the first line of stdin instead of a prompt (for scripts).",
)
@_store_options
def add(name, role, display_name, pin_stdin, data_dir, database_url) -> None:
    """Add the account NAME; its PIN or password is asked twice (hidden)."""
    why = check_username(name)
    if why:
        _usage(why)
    _add(name, role, display_name, pin_stdin, data_dir, database_url)


@user_errors
def _add(name, role, display_name, pin_stdin, data_dir, database_url) -> None:
    from ..errors import InputError
    from ..records.store import StoreError

    with _open(data_dir, database_url, create=True) as store:
        if any(r["username"] == name for r in store.operators()):  # before asking the PIN
            raise StoreError(f"operator {name!r}: already exists")
        if pin_stdin:
            secret = sys.stdin.readline().removesuffix("\n").removesuffix("\r")  # LF or CRLF
        else:
            secret = click.prompt(f"PIN or password for {name}", hide_input=True, confirmation_prompt=True, err=True)
        why = check_secret(secret)
        if why:
            _usage(why)
        try:
            store.create_operator(name, secret, role, display_name=display_name)
        except InputError as exc:  # a rule of the store's that the checks above do not know
            _usage(str(exc))
    if not (secret.isdigit() and len(secret) <= KEYPAD_DIGITS):
        click.echo(
            f"note: the app's sign-in keypad types digits only, at most {KEYPAD_DIGITS}: {name} cannot "
            f"sign in on the tablet with this secret",
            err=True,
        )
    click.echo(f"added {name} ({role})")


@users.command("list")
@_store_options
@user_errors
def list_(data_dir, database_url) -> None:
    """One account a line: NAME, ROLE, active|disabled, created (UTC), display name — tab-separated."""
    with _open(data_dir, database_url, create=False) as store:
        rows = store.operators()
    if not rows:
        click.echo("no accounts yet (the first sign-in in the app creates an admin)", err=True)
    for r in rows:
        created = r["created_at"].strftime("%Y-%m-%dT%H:%MZ") if r["created_at"] else ""
        click.echo(
            "\t".join(
                (r["username"], r["role"], "disabled" if r["disabled"] else "active", created, r["display_name"] or "")
            )
        )


@users.command("disable")
@click.argument("name")
@_store_options
@user_errors
def disable(name, data_dir, database_url) -> None:
    """Stop NAME signing in; the account and what it did stay in the records."""
    with _open(data_dir, database_url, create=False) as store:
        changed = store.disable_operator(name)
    if changed:
        click.echo(f"disabled {name}")
    else:
        click.echo(f"{name} was already disabled", err=True)


@users.command("unlock")
@click.argument("name")
@_store_options
@user_errors
def unlock(name, data_dir, database_url) -> None:
    """Let NAME sign in again after too many wrong PINs (its failure count starts again); audited."""
    with _open(data_dir, database_url, create=False) as store:
        st = store.login_state(name)
        changed = store.unlock_operator(name, actor=_actor())
    if changed:
        click.echo(
            f"unlocked {name} ({st.failures} failed attempt(s) since its last sign-in{', locked' if st.locked else ''})"
        )
    else:
        click.echo(f"{name} was not locked", err=True)
