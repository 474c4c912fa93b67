"""The FastAPI application: composed from settings, database, artifact store and job runner.

One process, one uvicorn worker: the live link, the viser scenes and the WebSocket subscribers
live in its memory (``gaitdash serve`` refuses more workers). Analyses run in the job runner's
threads, never on the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import os
import sys
from collections.abc import AsyncIterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI, Request
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from sqlalchemy import func, select

from app.auth import Clinician, WebSocketRegistry
from app.db import Database, migrate
from app.errors import ApiError, install_error_handlers
from app.jobs import JobRunner
from app.models import Session
from app.processes import die_with_parent
from app.security import SecurityHeaders, restrict_data_dir
from app.settings import Settings
from app.storage import ArtifactStore
from fusion import Recording

__all__ = ["AppState", "create_app", "state_of"]

log = logging.getLogger("gaitdash")


@dataclass
class AppState:
    settings: Settings
    db: Database
    store: ArtifactStore
    jobs: JobRunner
    sockets: WebSocketRegistry
    live: Any = None
    emulator: Any = None
    import_pool: Any = None
    viewers: Any = None
    upload_limiter: Any = None
    login_throttle: Any = None
    series: Any = None  # app.series_service.SeriesService


async def state_of(request: Request) -> AppState:
    """The server's state (a dependency: async, since it waits for nothing — a sync one took a
    request thread from the pool every route shares)."""
    st: AppState | None = getattr(request.app.state, "gaitdash", None)
    if st is None:
        raise ApiError(503, "starting", "the server is still starting")
    return st


def _load_recording(data: bytes) -> Recording:
    from app.importers.session_format import import_session

    return import_session(data)[0]


def create_app(settings: Settings) -> FastAPI:
    """The app for ``settings``; the database is migrated and swept when it starts."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        tightened = restrict_data_dir(settings.data_dir)
        if tightened:
            log.warning("data directory: %d entries were readable by others: now owner-only",
                        tightened)
        migrate(settings.database_url)
        db = Database(settings.database_url)
        store = ArtifactStore(settings.artifact_dir, settings.tmp_dir)
        swept = store.sweep_tmp()
        jobs = JobRunner(db, store, workers=settings.analysis_workers,
                         filter_settings=settings.filter_settings(),
                         load_recording=_load_recording)
        st = AppState(settings, db, store, jobs, WebSocketRegistry())
        from app.series_service import SeriesService

        st.series = SeriesService.from_settings(settings)
        from app.ratelimit import Limiter, parse_rate

        per, window = parse_rate(settings.upload_rate)
        st.upload_limiter = Limiter("uploads", concurrent=settings.upload_concurrent,
                                    per_window=per, window_s=window)
        from app.ratelimit import FailureThrottle

        fails, fail_window = parse_rate(settings.login_failures)
        st.login_throttle = FailureThrottle("sign-ins", max_failures=fails,
                                            window_s=fail_window)
        admin = _first_admin(db, settings)
        app.state.gaitdash = st
        recovered = jobs.recover()
        from app.live import LiveManager, recover_journal

        for session_id in recovered.pop("interrupted_ids"):
            recover_journal(st, session_id)
        st.live = LiveManager(st)
        from app.viewer import ViewerHub

        live = st.live
        st.viewers = ViewerHub(live_state=lambda: live.snapshot if live.active else None)
        st.import_pool = ProcessPoolExecutor(max_workers=1,
                                             mp_context=multiprocessing.get_context("spawn"),
                                             initializer=die_with_parent,
                                             initargs=(os.getpid(),))
        if settings.extra.get("emulator"):
            from hardware.emulated_patient import PatientEmulator

            # the subject stands until a recording starts, then walks (hardware/emulated_patient)
            st.emulator = PatientEmulator(mode=settings.xbee_mode,
                                          link=settings.data_dir / "emulator.tty",
                                          register=False)
            st.emulator.start()
            st.settings = st.settings.with_(serial_port=st.emulator.path)
        log.info("gaitdash started: %s; tmp files swept: %d", recovered, swept)
        if settings.seed_demo:
            with db.session() as s:
                empty = s.scalar(select(func.count()).select_from(Session)) == 0
            if empty:
                from app.demo import add_demo_session

                add_demo_session(st, owner=admin)
        from app.viser_page import viser_page
        from fusion import warm_up

        viser_page()  # the 3D page's CSP hashes: a client this server cannot pin fails here
        warm_up()
        from app.revocation import sweep_forever

        sweeper = asyncio.create_task(sweep_forever(st))
        try:
            yield
        finally:
            sweeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sweeper
            st.viewers.close_all()
            if st.live is not None and st.live.active:
                st.live.stop()
            if st.emulator is not None:
                st.emulator.stop()
            jobs.shutdown()
            st.series.close()
            _stop_pool(st.import_pool)
            db.dispose()

    docs = {} if settings.dev_docs else {"docs_url": None, "redoc_url": None}
    app = FastAPI(title="gaitdash", version="0.1.0", lifespan=lifespan, openapi_url=None,
                  **docs,  # type: ignore[arg-type]
                  description="Gait sessions from the seven-module MARG suit: upload, analyse "
                              "with the double-stage fusion, read series and agreement.")
    install_error_handlers(app)
    from app.gate import CredentialGate

    app.add_middleware(CredentialGate)  # inside SecurityHeaders: its 401s get the headers too
    app.add_middleware(SecurityHeaders)
    from app.routers import (
        auth,
        health,
        live,
        mapping,
        modules,
        sessions,
        sharing,
        subjects,
        users,
        viewer,
    )

    app.include_router(health.router)
    app.include_router(auth.router)
    app.include_router(sharing.router)
    app.include_router(users.router)
    app.include_router(live.router)
    app.include_router(modules.router)
    app.include_router(subjects.router)
    app.include_router(sessions.router)
    app.include_router(mapping.router)
    app.include_router(viewer.router)
    from app.routers import ui
    app.include_router(ui.router)
    _serve_schema(app)
    return app


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Stop the import worker now: a parse in progress is abandoned (its upload answers 503
    or never completes; nothing was stored yet), and the process is gone before we are."""
    pool.shutdown(wait=False, cancel_futures=True)
    # the executor offers no public "terminate"; its worker processes are in ``_processes``
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            proc.terminate()
            proc.join(timeout=5)


def _serve_schema(app: FastAPI) -> None:
    """``/openapi.json`` for signed-in clinicians only (FastAPI's own is public); the Swagger
    page (development only) asks for it with the browser's cookie."""
    schema: dict[str, Any] = {}

    @app.get("/openapi.json", include_in_schema=False)
    def openapi(who: Clinician) -> JSONResponse:
        if not schema:
            schema.update(get_openapi(title=app.title, version=app.version,
                                      description=app.description, routes=app.routes))
        return JSONResponse(schema)


def _first_admin(db: Database, settings: Settings) -> str:
    """The first administrator's id; on a fresh install it is created now and its random
    password printed once, on the console whatever the log level (as Jupyter prints its
    token): no default password ever exists."""
    from app.accounts import ensure_first_admin

    admin, password = ensure_first_admin(db)
    if password is not None:
        where = settings.public_origin or settings.origins[0]
        print(f"\ngaitdash: first start: created the administrator account\n"
              f"    user name: {admin.username}\n    password:  {password}\n"
              f"  Sign in at {where}/ — the password is shown only this once; change it with\n"
              f"  'gaitdash user passwd {admin.username}'. Add clinicians with "
              f"'gaitdash user add NAME'.\n", file=sys.stderr, flush=True)
    return admin.id
