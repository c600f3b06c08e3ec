"""A throwaway PostgreSQL server for the store's tests (module scope), as the ``postgres`` user when run as root."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

import pytest
import sqlalchemy as sa


def _pg_bin() -> Path | None:
    exe = shutil.which("initdb")
    if exe:
        return Path(os.path.realpath(exe)).parent
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return Path(found[-1]).parent if found else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def pg_server():
    bindir = _pg_bin()
    if bindir is None:
        pytest.skip(
            "PostgreSQL is not installed (Debian: apt-get install -y postgresql); PostgreSQL store tests skipped"
        )
    pytest.importorskip("psycopg", reason="psycopg is not installed (pip install 'psycopg[binary]')")
    as_root = os.geteuid() == 0
    prefix: list[str] = []
    if as_root:
        try:
            pw = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no `postgres` user to run the server as")
        prefix = ["runuser", "-u", "postgres", "--"]
    root = Path(tempfile.mkdtemp(prefix="woundview-pg-"))
    if as_root:
        os.chown(root, pw.pw_uid, pw.pw_gid)
    os.chmod(root, 0o700)
    port = _free_port()
    run = lambda *cmd: subprocess.run([*prefix, *cmd], check=True, capture_output=True, timeout=120)  # noqa: E731
    try:
        run(str(bindir / "initdb"), "-D", str(root / "db"), "-A", "trust", "-U", "postgres", "--no-sync", "-E", "UTF8")
        run(
            str(bindir / "pg_ctl"),
            "-D",
            str(root / "db"),
            "-l",
            str(root / "log"),
            "-w",
            "-t",
            "60",
            "-o",
            f"-k {root} -p {port} -c listen_addresses='' -c fsync=off",
            "start",
        )
    except subprocess.CalledProcessError as exc:
        shutil.rmtree(root, ignore_errors=True)
        pytest.fail(f"could not start PostgreSQL: {exc.stderr.decode(errors='replace')}")
    base = f"postgresql+psycopg://postgres@/postgres?host={root}&port={port}"
    yield {"base": base, "root": root, "port": port, "n": [0]}
    subprocess.run(
        [*prefix, str(bindir / "pg_ctl"), "-D", str(root / "db"), "-m", "immediate", "stop"],
        capture_output=True,
        timeout=60,
    )
    shutil.rmtree(root, ignore_errors=True)


def _new_pg_database(pg) -> str:
    pg["n"][0] += 1
    name = f"wv_test_{pg['n'][0]}"
    eng = sa.create_engine(pg["base"], isolation_level="AUTOCOMMIT")
    with eng.connect() as c:
        c.exec_driver_sql(f"CREATE DATABASE {name}")
    eng.dispose()
    return f"postgresql+psycopg://postgres@/{name}?host={pg['root']}&port={pg['port']}"


@pytest.fixture(params=["sqlite", "postgresql"])
def backend(request, tmp_path):
    """(data dir, database URL or None) of an empty store on each backend."""
    if request.param == "sqlite":
        return tmp_path / "data", None
    pg = request.getfixturevalue("pg_server")
    return tmp_path / "data", _new_pg_database(pg)
