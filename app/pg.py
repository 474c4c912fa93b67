"""A throwaway PostgreSQL server for tests and CI: one cluster in a temporary directory.

Why a cluster of our own rather than the machine's: CI runs on a fresh clone as root, where the
system cluster may be down, absent or configured differently; a private cluster (its own
directory, a free port on 127.0.0.1, trust authentication, no fsync) starts in about a second,
depends on nothing installed beyond the server binaries, and is deleted afterwards.

PostgreSQL refuses to run as root, so when we are root every server command runs as the
``postgres`` system user (Debian's packages create it) and the cluster directory belongs to it.
As any other user the server simply runs as that user. Either way the superuser role is named
``postgres``, so the URL has the same shape everywhere.

Only the standard library is needed to start and stop a cluster (``.ci/run`` calls this module
before the test dependencies matter); :func:`create_database` and :func:`drop_database` use
SQLAlchemy, imported when called.

Command line (what ``.ci/run`` uses)::

    python -m app.pg start --dir DIR --print-url   # prints the SQLAlchemy URL
    python -m app.pg stop --dir DIR                # stops every cluster started under DIR
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pwd
import re
import shutil
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

__all__ = [
    "DEFAULT_DATABASE",
    "PgError",
    "TempCluster",
    "cannot_start_reason",
    "create_database",
    "drop_database",
    "find_bindir",
    "start_temp_cluster",
    "stop_clusters_under",
]

DEFAULT_DATABASE = "gaitdash_test"
SUPERUSER = "postgres"
HOST = "127.0.0.1"
STATE_FILE = "cluster.json"
_ROOT_PREFIX = "gaitdash-pg-"
_NAME_RE = re.compile(r"[a-z_][a-z0-9_]{0,62}")
_START_TIMEOUT_S = 60
_STOP_TIMEOUT_S = 30


class PgError(RuntimeError):
    """A throwaway cluster could not be started or stopped; the message says why."""


def find_bindir() -> Path | None:
    """The directory with ``initdb``/``pg_ctl``: ``$GAITDASH_PG_BINDIR``, else the newest
    Debian ``/usr/lib/postgresql/<major>/bin`` (not on PATH there), else ``initdb`` on PATH."""
    env = os.environ.get("GAITDASH_PG_BINDIR")
    if env:
        return Path(env) if (Path(env) / "initdb").is_file() else None
    debian = [p for p in Path("/usr/lib/postgresql").glob("*/bin") if (p / "initdb").is_file()]
    if debian:
        def major(p: Path) -> float:
            try:
                return float(p.parent.name)
            except ValueError:
                return -1.0
        return max(debian, key=major)
    on_path = shutil.which("initdb")
    return Path(on_path).parent if on_path else None


def _server_user() -> pwd.struct_passwd | None:
    """Who runs the server: ``postgres`` when we are root (the server refuses root), else
    ``None`` (ourselves)."""
    if os.geteuid() != 0:
        return None
    try:
        return pwd.getpwnam(SUPERUSER)
    except KeyError:
        raise PgError("running as root, and there is no 'postgres' system user to run the "
                      "server as (install Debian's 'postgresql' package, which creates it)"
                      ) from None


def cannot_start_reason() -> str | None:
    """Why :func:`start_temp_cluster` cannot work here, or ``None`` when it can."""
    if find_bindir() is None:
        return ("no PostgreSQL server binaries (initdb) found: install them "
                "(Debian: apt-get install postgresql) or set GAITDASH_PG_BINDIR")
    try:
        _server_user()
    except PgError as e:
        return str(e)
    return None


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def _reachable(path: Path, user: pwd.struct_passwd) -> bool:
    """Can ``user`` traverse every directory down to ``path``? (A 0700 parent owned by root,
    such as pytest's /tmp/pytest-of-root, would stop the server at its own data directory.)"""
    groups = {user.pw_gid} | {g for g in os.getgrouplist(user.pw_name, user.pw_gid)}
    for d in [path, *path.parents]:
        st = d.stat()
        if st.st_uid == user.pw_uid:
            bit = stat.S_IXUSR
        elif st.st_gid in groups:
            bit = stat.S_IXGRP
        else:
            bit = stat.S_IXOTH
        if not st.st_mode & bit:
            return False
    return True


def _alive(pid: int) -> bool:
    """Is ``pid`` a live process (a zombie, dead but not yet reaped by init, counts as gone)?"""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat_line = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat_line.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


@dataclass
class TempCluster:
    """A running throwaway cluster. ``url`` is the SQLAlchemy URL of its test database."""

    url: str
    root: Path
    port: int
    pid: int
    bindir: Path
    run_as: str | None = None
    database: str = DEFAULT_DATABASE
    _stopped: bool = field(default=False, repr=False)

    @property
    def data_dir(self) -> Path:
        return self.root / "data"

    @property
    def log_file(self) -> Path:
        return self.root / "postgres.log"

    def url_for(self, database: str) -> str:
        """The URL of another database on this server."""
        return f"postgresql+psycopg://{SUPERUSER}@{HOST}:{self.port}/{database}"

    def stop(self, *, remove: bool = True) -> None:
        """Stop the server (fast shutdown, then immediate, then SIGKILL) and delete its
        directory. Idempotent: a cluster stopped twice, or already gone, is fine."""
        if self._stopped:
            return
        if self.data_dir.is_dir() and _alive(self.pid):
            for mode in ("fast", "immediate"):
                with contextlib.suppress(PgError):
                    _run(self.bindir / "pg_ctl", "-D", self.data_dir, "-m", mode, "-w",
                         "-t", str(_STOP_TIMEOUT_S), "stop", run_as=self.run_as,
                         cwd=self.root)
                if _wait_gone(self.pid, 5.0):
                    break
            else:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.pid, signal.SIGKILL)
                if not _wait_gone(self.pid, 5.0):
                    raise PgError(f"PostgreSQL (pid {self.pid}) did not stop; see "
                                  f"{self.log_file}")
        self._stopped = True
        if remove:
            shutil.rmtree(self.root, ignore_errors=True)

    def to_json(self) -> dict[str, Any]:
        return {"url": self.url, "root": str(self.root), "port": self.port, "pid": self.pid,
                "bindir": str(self.bindir), "run_as": self.run_as, "database": self.database}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TempCluster:
        return cls(url=d["url"], root=Path(d["root"]), port=int(d["port"]), pid=int(d["pid"]),
                   bindir=Path(d["bindir"]), run_as=d.get("run_as"),
                   database=d.get("database", DEFAULT_DATABASE))

    def __enter__(self) -> TempCluster:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


def _wait_gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while _alive(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _run(*cmd: str | Path, run_as: str | None, cwd: Path,
         timeout_s: float = _START_TIMEOUT_S + 30) -> str:
    """Run a server command, as ``run_as`` when given (we are root then). Raise
    :class:`PgError` with its output when it fails."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PG")}
    env["LC_ALL"] = "C"
    kwargs: dict[str, Any] = {}
    if run_as is not None:
        pw = pwd.getpwnam(run_as)
        kwargs = {"user": pw.pw_uid, "group": pw.pw_gid, "extra_groups": []}
        env.update(HOME=pw.pw_dir, USER=run_as, LOGNAME=run_as)
    argv = [str(c) for c in cmd]
    try:
        proc = subprocess.run(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, timeout=timeout_s, check=False,
                              **kwargs)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise PgError(f"{' '.join(argv)}: {e}") from e
    if proc.returncode != 0:
        raise PgError(f"{' '.join(argv)} exited {proc.returncode}:\n"
                      f"{proc.stdout.strip()}\n{proc.stderr.strip()}".rstrip())
    return proc.stdout


def _log_tail(path: Path, lines: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no server log)"


def start_temp_cluster(base_dir: str | Path, *, port: int | None = None,
                       database: str = DEFAULT_DATABASE) -> TempCluster:
    """Create and start a cluster in a new directory under ``base_dir``, listening only on
    127.0.0.1:``port`` (a free one by default) and a Unix socket in that directory, with the
    empty database ``database``. Stop it with :meth:`TempCluster.stop`.

    Trust authentication, ``fsync=off``: a throwaway server for tests, never for data.
    """
    if not _NAME_RE.fullmatch(database):
        raise PgError(f"database name {database!r}: use lower-case letters, digits, '_'")
    bindir = find_bindir()
    if bindir is None:
        raise PgError(cannot_start_reason() or "no PostgreSQL binaries")
    user = _server_user()
    run_as = user.pw_name if user is not None else None
    base = Path(base_dir).resolve()
    base.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix=_ROOT_PREFIX, dir=base))
    try:
        if user is not None:
            os.chown(root, user.pw_uid, user.pw_gid)
            if not _reachable(root, user):
                raise PgError(f"the '{user.pw_name}' user cannot reach {root}: make every "
                              f"directory above it traversable (e.g. chmod o+x {base})")
        _run(bindir / "initdb", "-D", root / "data", "-U", SUPERUSER, "-A", "trust",
             "-E", "UTF8", "--locale=C", "--no-sync", run_as=run_as, cwd=root)
        chosen = _start(root, bindir, run_as, port)
        pid = int((root / "data" / "postmaster.pid").read_text().split()[0])
        cluster = TempCluster(url="", root=root, port=chosen, pid=pid, bindir=bindir,
                              run_as=run_as, database=database)
        cluster.url = cluster.url_for(database)
        try:
            _run(bindir / "createdb", "-h", HOST, "-p", str(chosen), "-U", SUPERUSER,
                 database, run_as=run_as, cwd=root)
        except PgError:
            cluster.stop()
            raise
        (root / STATE_FILE).write_text(json.dumps(cluster.to_json(), indent=1))
        return cluster
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)
        raise


def _settings(root: Path, port: int) -> str:
    """Appended to postgresql.conf (rather than given on the command line, so that a manual
    ``pg_ctl restart`` keeps them): loopback and our own socket directory only, no fsync."""
    return ("\n# gaitdash throwaway test cluster (app/pg.py)\n"
            f"listen_addresses = '{HOST}'\n"
            f"port = {port}\n"
            f"unix_socket_directories = '{root}'\n"
            "fsync = off\nsynchronous_commit = off\nfull_page_writes = off\n"
            "max_connections = 50\nshared_buffers = 32MB\n")


def _start(root: Path, bindir: Path, run_as: str | None, port: int | None) -> int:
    """Start the server, retrying on another free port if one was taken in between."""
    conf = root / "data" / "postgresql.conf"
    template = conf.read_text()
    attempts = 1 if port is not None else 3
    err: PgError | None = None
    for _ in range(attempts):
        chosen = port if port is not None else _free_port()
        conf.write_text(template + _settings(root, chosen))
        try:
            _run(bindir / "pg_ctl", "-D", root / "data", "-l", root / "postgres.log", "-w",
                 "-t", str(_START_TIMEOUT_S), "start", run_as=run_as, cwd=root)
            return chosen
        except PgError as e:
            err = PgError(f"{e}\n--- server log ---\n{_log_tail(root / 'postgres.log')}")
    assert err is not None
    raise err


def stop_clusters_under(base_dir: str | Path) -> int:
    """Stop every cluster :func:`start_temp_cluster` made under ``base_dir`` (what the CLI's
    ``stop`` does, from the state files). Returns how many were stopped."""
    n = 0
    for state in sorted(Path(base_dir).glob(f"{_ROOT_PREFIX}*/{STATE_FILE}")):
        TempCluster.from_json(json.loads(state.read_text())).stop()
        n += 1
    return n


def _admin_engine(url: str) -> Any:
    """An autocommit engine on the server's ``postgres`` database (CREATE/DROP DATABASE cannot
    run inside a transaction), without a pool so that nothing stays connected."""
    from sqlalchemy import create_engine
    from sqlalchemy.engine import make_url
    from sqlalchemy.pool import NullPool

    return create_engine(make_url(url).set(database="postgres"), isolation_level="AUTOCOMMIT",
                         poolclass=NullPool)


def _admin_execute(url: str, name: str, sql: str) -> None:
    """Run one database-level statement (``CREATE``/``DROP DATABASE``) outside a transaction."""
    from sqlalchemy import text

    if not _NAME_RE.fullmatch(name):
        raise ValueError(f"database name {name!r}: use lower-case letters, digits, '_'")
    engine = _admin_engine(url)
    try:
        with engine.connect() as conn:
            conn.execute(text(sql))
    finally:
        engine.dispose()


def create_database(url: str, name: str) -> str:
    """Create the empty database ``name`` on the server of ``url``; return its URL."""
    from sqlalchemy.engine import make_url

    _admin_execute(url, name, f'CREATE DATABASE "{name}"')
    return make_url(url).set(database=name).render_as_string(hide_password=False)


def drop_database(url: str, name: str) -> None:
    """Drop ``name`` on the server of ``url``, ending any connection still open to it."""
    _admin_execute(url, name, f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.pg", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    start = sub.add_parser("start", help="start a throwaway cluster under --dir")
    start.add_argument("--dir", required=True, type=Path)
    start.add_argument("--port", type=int, default=None)
    start.add_argument("--database", default=DEFAULT_DATABASE)
    start.add_argument("--print-url", action="store_true", help="print only the URL")
    stop = sub.add_parser("stop", help="stop every cluster started under --dir")
    stop.add_argument("--dir", required=True, type=Path)
    args = parser.parse_args(argv)
    try:
        if args.command == "start":
            c = start_temp_cluster(args.dir, port=args.port, database=args.database)
            if args.print_url:
                print(c.url)
            else:
                print(f"PostgreSQL pid {c.pid} on {HOST}:{c.port}, data in {c.data_dir}\n"
                      f"{c.url}")
        else:
            n = stop_clusters_under(args.dir)
            print(f"stopped {n} PostgreSQL cluster(s) under {args.dir}", file=sys.stderr)
    except PgError as e:
        print(f"app.pg: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
