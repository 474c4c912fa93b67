"""Shared fixtures: the databases the server's tests run against (SQLite and PostgreSQL), and
one analysed synthetic walk.

PostgreSQL comes from ``$GAITDASH_TEST_PG_URL`` (``.ci/run`` starts a throwaway cluster and
exports it), else from a throwaway cluster this session starts itself (:mod:`app.pg`) when the
server binaries are here. Without either, PostgreSQL tests fail in CI (``CI=true``: a green run
must not hide a backend that was never tested) and are skipped with the reason elsewhere.
Nothing is started unless a test asks for PostgreSQL.
"""

from __future__ import annotations

import os
import re
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import pytest

from app import pg

if TYPE_CHECKING:
    from fusion import Analysis

PG_URL_ENV = "GAITDASH_TEST_PG_URL"
BACKENDS = ("sqlite", "postgresql")


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def pg_unavailable(reason: str) -> NoReturn:
    """Fail in CI, skip elsewhere: the one place that decides what a missing server means."""
    msg = (f"PostgreSQL tests need a server: {reason} (or point {PG_URL_ENV} at one: "
           "postgresql+psycopg://USER@127.0.0.1:PORT/DB; .ci/run starts one and sets it)")
    if in_ci():
        pytest.fail(msg, pytrace=False)
    pytest.skip(msg)


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    """The URL of a PostgreSQL database this session may use (and create databases beside)."""
    url = os.environ.get(PG_URL_ENV)
    if url:
        yield url
        return
    reason = pg.cannot_start_reason()
    if reason is not None:
        pg_unavailable(f"{PG_URL_ENV} is not set and {reason}")
    # Not under pytest's basetemp: /tmp/pytest-of-root is 0700, closed to the postgres user.
    try:
        cluster = pg.start_temp_cluster(tempfile.gettempdir())
    except pg.PgError as e:
        pg_unavailable(f"{PG_URL_ENV} is not set and a throwaway cluster failed to start: {e}")
    try:
        yield cluster.url
    finally:
        cluster.stop()


@pytest.fixture(scope="session")
def pg_startable() -> None:
    """For tests of :mod:`app.pg` itself: this machine can start a throwaway cluster."""
    reason = pg.cannot_start_reason()
    if reason is not None:
        pg_unavailable(reason)


@pytest.fixture(scope="session")
def sqlite_url(tmp_path_factory: pytest.TempPathFactory) -> str:
    return f"sqlite:///{tmp_path_factory.mktemp('sqlite') / 'gaitdash.db'}"


@pytest.fixture(scope="session")
def database_urls(sqlite_url: str, pg_url: str) -> list[str]:
    """``[sqlite URL, PostgreSQL URL]``, in the order of the ``db_url`` ids (``BACKENDS``)."""
    return [sqlite_url, pg_url]


def _module_db_name(request: pytest.FixtureRequest) -> str:
    stem = re.sub(r"[^a-z0-9_]", "_", Path(str(request.path)).stem.lower())[:30]
    return f"gaitdash_{stem}_{uuid.uuid4().hex[:8]}"


@pytest.fixture(scope="module", params=BACKENDS, ids=BACKENDS)
def db_url(request: pytest.FixtureRequest,
           tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A fresh, empty database per test module and backend: a new SQLite file, or a new
    PostgreSQL database (CREATE DATABASE with a unique name, dropped after the module)."""
    name = _module_db_name(request)
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path_factory.mktemp(name) / 'gaitdash.db'}"
        return
    server = request.getfixturevalue("pg_url")
    url = pg.create_database(server, name)
    try:
        yield url
    finally:
        pg.drop_database(server, name)


@pytest.fixture(scope="session")
def walk_analysis() -> Analysis:
    """The analysis of the synthetic clean walk (seed 0), calibrated: the series and export
    tests' recording (2 437 samples at 200 Hz, all seven segments, chain aligned)."""
    from fusion import analyse_recording, synthetic

    return analyse_recording(synthetic.walk(0, "clean").recording,
                             calibrations=synthetic.suit_calibrations(0, "clean"))


@pytest.fixture
def fresh_url(db_url: str, request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A second, empty database on the same backend as ``db_url`` (a restore target)."""
    if db_url.startswith("sqlite"):
        yield f"sqlite:///{tmp_path / 'restored.db'}"
        return
    server = request.getfixturevalue("pg_url")
    name = f"gaitdash_fresh_{uuid.uuid4().hex[:10]}"
    url = pg.create_database(server, name)
    try:
        yield url
    finally:
        pg.drop_database(server, name)



@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Debian's Chromium, headless, with the closed-network flags, for one browser test
    module (the browser modules import ``test_browser``, which skips them without it)."""
    from playwright.sync_api import sync_playwright
    from test_browser import CHROMIUM, CHROMIUM_ARGS

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where the browser tests' screenshots go (``$GAITDASH_SCREENSHOTS``: CI keeps them)."""
    from test_browser import screenshot_dir

    return screenshot_dir(tmp_path_factory)
