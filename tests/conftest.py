"""Shared fixtures: a real PostgreSQL server for the store's tests, and stores on both backends.

The server is a throw-away cluster (``initdb`` in a temporary folder, ``pg_ctl start`` on a Unix
socket only, no TCP port), started once per test run and stopped at its end. It needs the
PostgreSQL server binaries (Debian: ``apt-get install postgresql``; ``.ci/run`` installs them).
Without them the PostgreSQL cases are skipped, unless ASNEEDED_REQUIRE_POSTGRES=1 (as in CI),
which turns the absence into a failure.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterator
from itertools import count
from pathlib import Path

import pytest

from asneeded.store import Store
from clitools import readonly_folder


def _pg_bin() -> Path | None:
    found = shutil.which("pg_ctl")
    if found:
        return Path(found).resolve().parent
    versions = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"))
    return Path(versions[-1]).parent if versions else None


def _as_server_user(cmd: list[str]) -> list[str]:
    """PostgreSQL refuses to run as root: run it as the ``postgres`` system user then."""
    if os.geteuid() != 0:
        return cmd
    return ["runuser", "-u", "postgres", "--", *cmd]


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[str]:
    """A running PostgreSQL server; yields the folder of its Unix socket."""
    bindir = _pg_bin()
    if bindir is None:
        why = "PostgreSQL server binaries not found (apt-get install postgresql)"
        if os.environ.get("ASNEEDED_REQUIRE_POSTGRES") == "1":
            pytest.fail(why)
        pytest.skip(why)
    root = Path(tempfile.mkdtemp(prefix="asneeded-pg-"))
    if os.geteuid() == 0:
        shutil.chown(root, "postgres")
    data, sock = root / "data", root
    subprocess.run(
        _as_server_user(
            [str(bindir / "initdb"), "-D", str(data), "-U", "postgres", "-A", "trust", "-E", "UTF8"]
        ),
        check=True,
        capture_output=True,
    )
    options = f"-k {sock} -c listen_addresses='' -c fsync=off"
    pg_ctl = [str(bindir / "pg_ctl"), "-D", str(data)]
    subprocess.run(
        _as_server_user([*pg_ctl, "-o", options, "-w", "-l", str(root / "log"), "start"]),
        check=True,
        capture_output=True,
    )
    try:
        yield str(sock)
    finally:
        subprocess.run(
            _as_server_user([*pg_ctl, "-m", "fast", "stop"]),
            check=False,
            capture_output=True,
        )
        shutil.rmtree(root, ignore_errors=True)


_databases = count(1)


@pytest.fixture
def postgres_url(postgres_server: str) -> str:
    """A fresh, empty database on the test server, as an SQLAlchemy URL."""
    import psycopg

    name = f"asneeded_test_{os.getpid()}_{next(_databases)}"
    with psycopg.connect(
        host=postgres_server, user="postgres", dbname="postgres", autocommit=True
    ) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    return f"postgresql+psycopg://postgres@/{name}?host={postgres_server}"


@pytest.fixture(params=["sqlite", "postgresql"])
def open_store(request: pytest.FixtureRequest, tmp_path: Path) -> Callable[[], Store]:
    """Opens the same store each call: a SQLite file, or a database on the PostgreSQL server
    (its tick files in a temporary folder)."""
    if request.param == "sqlite":
        path = tmp_path / "study.db"
        return lambda: Store(path)
    url = request.getfixturevalue("postgres_url")
    return lambda: Store(url, ticks_dir=tmp_path / "study.ticks")


@pytest.fixture
def readonly(tmp_path: Path) -> Path:
    """A folder no file can be created in (see clitools.readonly_folder)."""
    found = readonly_folder(tmp_path)
    if found is None:
        pytest.skip("no folder here refuses writes")
    return found
