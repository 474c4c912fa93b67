"""app.pg: a throwaway PostgreSQL cluster starts on 127.0.0.1 only, serves psycopg and
SQLAlchemy, makes and drops databases, and leaves no process or directory behind."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import psycopg
import pytest
from sqlalchemy import create_engine, text

from app import pg

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cluster(pg_startable: None) -> Iterator[pg.TempCluster]:
    """A cluster of this module's own (the helper itself is under test, not the CI one)."""
    c = pg.start_temp_cluster(tempfile.gettempdir())
    try:
        yield c
    finally:
        c.stop()


def test_psycopg_connects_over_loopback(cluster: pg.TempCluster) -> None:
    with psycopg.connect(host="127.0.0.1", port=cluster.port, user="postgres",
                         dbname=pg.DEFAULT_DATABASE, connect_timeout=5) as conn:
        addr, db, listen = conn.execute(
            "SELECT host(inet_server_addr()), current_database(), "
            "current_setting('listen_addresses')").fetchone() or (None, None, None)
    assert (addr, db, listen) == ("127.0.0.1", "gaitdash_test", "127.0.0.1")


def test_sqlalchemy_engine_from_url(cluster: pg.TempCluster) -> None:
    assert cluster.url == f"postgresql+psycopg://postgres@127.0.0.1:{cluster.port}/gaitdash_test"
    engine = create_engine(cluster.url)
    try:
        with engine.begin() as conn:
            conn.execute(text("CREATE TABLE t (id serial PRIMARY KEY, v double precision)"))
            conn.execute(text("INSERT INTO t (v) VALUES (1.5), (2.5)"))
            assert conn.execute(text("SELECT sum(v) FROM t")).scalar_one() == 4.0
            conn.execute(text("DROP TABLE t"))
    finally:
        engine.dispose()


def test_server_runs_as_an_unprivileged_user(cluster: pg.TempCluster) -> None:
    uid = os.stat(f"/proc/{cluster.pid}").st_uid
    assert uid != 0
    if os.geteuid() == 0:
        assert cluster.run_as == "postgres"


def test_create_and_drop_database(cluster: pg.TempCluster) -> None:
    url = pg.create_database(cluster.url, "gaitdash_helper_x")
    assert url.endswith(f":{cluster.port}/gaitdash_helper_x")
    engine = create_engine(url)
    open_conn = engine.connect()  # left open on purpose: the drop must force it closed
    assert open_conn.execute(text("SELECT current_database()")).scalar_one() == \
        "gaitdash_helper_x"
    pg.drop_database(cluster.url, "gaitdash_helper_x")
    open_conn.invalidate()  # the server ended it
    engine.dispose()
    with psycopg.connect(host="127.0.0.1", port=cluster.port, user="postgres",
                         dbname="postgres") as conn:
        row = conn.execute("SELECT count(*) FROM pg_database WHERE datname = %s",
                           ("gaitdash_helper_x",)).fetchone()
    assert row == (0,)
    with pytest.raises(ValueError):
        pg.create_database(cluster.url, 'x"; DROP DATABASE postgres; --')


@pytest.mark.usefixtures("pg_startable")
def test_stop_removes_the_process_and_the_directory() -> None:
    c = pg.start_temp_cluster(tempfile.gettempdir())
    pid, root, port = c.pid, c.root, c.port
    assert pg._alive(pid)
    c.stop()
    assert not pg._alive(pid)
    assert not root.exists()
    with pytest.raises(psycopg.OperationalError):
        psycopg.connect(host="127.0.0.1", port=port, user="postgres", dbname="postgres",
                        connect_timeout=2)
    c.stop()  # idempotent


@pytest.mark.usefixtures("pg_startable")
def test_command_line_start_and_stop() -> None:
    """What .ci/run does: ``start --print-url`` prints only the URL; ``stop`` ends it."""
    base = Path(tempfile.mkdtemp(prefix="gaitdash-pg-cli-"))
    base.chmod(0o755)  # reachable by the postgres user when we are root
    try:
        out = subprocess.run([sys.executable, "-m", "app.pg", "start", "--dir", str(base),
                              "--print-url"], cwd=ROOT, capture_output=True, text=True,
                             check=True, timeout=120).stdout
        url = out.strip()
        assert url.startswith("postgresql+psycopg://postgres@127.0.0.1:")
        assert url.endswith("/gaitdash_test") and "\n" not in url
        state = next(base.glob("gaitdash-pg-*/cluster.json"))
        pid = pg.TempCluster.from_json(json.loads(state.read_text())).pid
        engine = create_engine(url)
        with engine.connect() as conn:
            assert conn.execute(text("SELECT 1")).scalar_one() == 1
        engine.dispose()
        subprocess.run([sys.executable, "-m", "app.pg", "stop", "--dir", str(base)], cwd=ROOT,
                       check=True, timeout=120, capture_output=True)
        assert not pg._alive(pid)
        assert not list(base.glob("gaitdash-pg-*"))
    finally:
        pg.stop_clusters_under(base)
        base.rmdir()


def test_unreachable_directory_is_refused_clearly(tmp_path: Path) -> None:
    """As root, a 0700 parent (pytest's own basetemp) would stop the postgres user: say so."""
    if os.geteuid() != 0 or pg.cannot_start_reason() is not None:
        pytest.skip("only root hands the cluster to another user")
    closed = tmp_path / "closed"
    closed.mkdir(mode=0o700)
    with pytest.raises(pg.PgError, match="cannot reach"):
        pg.start_temp_cluster(closed)
    assert not list(closed.iterdir())
