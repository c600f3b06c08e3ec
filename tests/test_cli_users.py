"""``woundview users``: operator accounts managed from the command line, each change audited, bad input one line."""

from __future__ import annotations

import subprocess
import sys

import pytest
from click.testing import CliRunner

from woundview.cli import main
from woundview.records import open_store
from woundview.records.store import DB_NAME


def run(args, data, stdin: str | None = None):
    return CliRunner().invoke(main, ["users", *args, "--data", str(data)], input=stdin)


def one_line_error(r) -> str:
    """stderr of a failed command: exactly one line starting "error:", never a traceback."""
    err = r.stderr.strip()
    assert r.exception is None or isinstance(r.exception, SystemExit), r.output  # not an exception of ours
    assert "Traceback" not in r.output
    assert err.startswith("error: ") and "\n" not in err, err
    assert r.stdout == ""
    return err


def test_add_asks_twice_and_the_app_can_sign_in(tmp_path):
    # the first pair differs: asked again; the PIN appears nowhere in the output
    r = run(["add", "nurse1"], tmp_path, stdin="1357\n2468\n2468\n2468\n")
    assert r.exit_code == 0, r.output
    assert r.stdout == "added nurse1 (operator)\n"
    assert "do not match" in r.stderr and "1357" not in r.output and "2468" not in r.output
    with open_store(tmp_path) as s:
        assert s.authenticate("nurse1", "1357") is None
        actor = s.authenticate("nurse1", "2468", origin="tablet")
        assert (actor.username, actor.role) == ("nurse1", "operator")
        (row,) = s.audit_entries(action="create_operator")
    assert row["detail"] == {"operator": "nurse1", "operator_role": "operator"}
    assert row["actor"].startswith("woundview users (") and row["origin"] == "command line"


def test_pin_from_stdin_role_list_and_disable(tmp_path):
    r = run(["add", "dr.b", "--role", "viewer", "--display-name", "Dr B", "--pin-stdin"], tmp_path, stdin="97531\n")
    assert r.exit_code == 0, r.output
    assert run(["add", "nurse2", "--pin-stdin"], tmp_path, stdin="8642\r\n").exit_code == 0  # CRLF from Windows
    r = run(["list"], tmp_path)
    assert r.exit_code == 0, r.output
    rows = [line.split("\t") for line in r.stdout.splitlines()]
    assert [(n, role, st, name) for n, role, st, _, name in rows] == [
        ("dr.b", "viewer", "active", "Dr B"),
        ("nurse2", "operator", "active", ""),
    ]
    assert all(c[3].endswith("Z") for c in rows)

    r = run(["disable", "nurse2"], tmp_path)
    assert r.exit_code == 0 and r.stdout == "disabled nurse2\n", r.output
    with open_store(tmp_path) as s:
        assert s.authenticate("nurse2", "8642") is None  # the right PIN, but disabled
        assert s.authenticate("dr.b", "97531") is not None
        assert [e["detail"] for e in s.audit_entries(action="disable_operator")] == [{"operator": "nurse2"}]
    assert [line.split("\t")[2] for line in run(["list"], tmp_path).stdout.splitlines()] == ["active", "disabled"]
    r = run(["disable", "nurse2"], tmp_path)  # again: nothing to do, nothing audited
    assert r.exit_code == 0 and "already disabled" in r.stderr
    with open_store(tmp_path) as s:
        assert len(s.audit_entries(action="disable_operator")) == 1


def test_a_non_digit_password_is_kept_with_a_note_about_the_keypad(tmp_path):
    r = run(["add", "admin1", "--role", "admin", "--pin-stdin"], tmp_path, stdin="correct horse\n")
    assert r.exit_code == 0 and "keypad" in r.stderr, r.output
    with open_store(tmp_path) as s:
        assert s.authenticate("admin1", "correct horse").role == "admin"


@pytest.mark.parametrize(
    "pin, why", [("12", "at least 4"), ("", "at least 4"), (" 2468", "spaces"), ("2468 ", "spaces")]
)
def test_a_pin_the_store_or_the_app_refuses_is_usage_error(tmp_path, pin, why):
    r = run(["add", "nurse1", "--pin-stdin"], tmp_path, stdin=pin + "\n")
    assert r.exit_code == 2
    assert why in one_line_error(r)
    with open_store(tmp_path) as s:
        assert s.operators() == [] and s.audit_entries(action="create_operator") == []


@pytest.mark.parametrize("name", ["nurse1 ", " ", "x" * 81, "a\tb"])
def test_a_name_the_app_cannot_sign_in_is_usage_error(tmp_path, name):
    r = run(["add", name, "--pin-stdin"], tmp_path, stdin="2468\n")
    assert r.exit_code == 2 and "user name" in one_line_error(r)
    assert not (tmp_path / DB_NAME).exists()


def test_existing_and_unknown_names(tmp_path):
    assert run(["add", "nurse1", "--pin-stdin"], tmp_path, stdin="2468\n").exit_code == 0
    r = run(["add", "nurse1"], tmp_path, stdin="")  # refused before any PIN is asked
    assert r.exit_code == 1 and "already exists" in one_line_error(r) and "PIN" not in r.stderr
    r = run(["disable", "nobody"], tmp_path)
    assert r.exit_code == 1 and "'nobody'" in one_line_error(r) and "not in the store" in r.stderr
    r = CliRunner().invoke(main, ["users", "add", "x", "--role", "superuser", "--data", str(tmp_path)])
    assert r.exit_code == 2  # click's own usage error


def test_no_store_or_an_unreadable_one(tmp_path):
    empty = tmp_path / "nothing"
    for args in (["list"], ["disable", "nurse1"]):
        r = run(args, empty)
        assert r.exit_code == 1 and "no records store" in one_line_error(r)
    assert not empty.exists()  # looking did not create a store
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / DB_NAME).write_bytes(b"this is not an SQLite database" * 100)
    for args, stdin in ((["list"], None), (["add", "nurse1", "--pin-stdin"], "2468\n")):
        r = run(args, bad, stdin)
        assert r.exit_code == 1 and "cannot open the database" in one_line_error(r)


def test_the_installed_command(tmp_path):
    """The real entry point: registered, the PIN from a pipe, stdout only the result."""
    p = subprocess.run(
        [sys.executable, "-m", "woundview", "users", "add", "nurse9", "--pin-stdin", "--data", str(tmp_path)],
        input="2468\n",
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0 and p.stdout == "added nurse9 (operator)\n", p.stderr
    p = subprocess.run(
        [sys.executable, "-m", "woundview", "users", "disable", "nobody", "--data", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 1 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr, p.stderr
