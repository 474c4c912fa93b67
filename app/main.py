"""The FastAPI application: composed from settings, database, artifact store and job runner.

One process, one uvicorn worker: the live link, the viser scenes and the WebSocket subscribers
live in its memory (``gaitdash serve`` refuses more workers). Analyses run in the job runner's
threads, never on the event loop.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import AsyncIterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI, Request
from sqlalchemy import func, select

from app.auth import WebSocketRegistry
from app.db import Database, migrate
from app.errors import ApiError, install_error_handlers
from app.jobs import JobRunner
from app.models import Session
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


def state_of(request: Request) -> AppState:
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
                         load_recording=_load_recording)
        st = AppState(settings, db, store, jobs, WebSocketRegistry())
        from app.ratelimit import Limiter, parse_rate

        per, window = parse_rate(settings.upload_rate)
        st.upload_limiter = Limiter("uploads", concurrent=settings.upload_concurrent,
                                    per_window=per, window_s=window)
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
                                             mp_context=multiprocessing.get_context("spawn"))
        if settings.extra.get("emulator"):
            from hardware.emulator import Emulator

            st.emulator = Emulator(mode=settings.xbee_mode,  # type: ignore[arg-type]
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

                add_demo_session(st)
        from app.viser_page import viser_page
        from fusion import warm_up

        viser_page()  # the 3D page's CSP hashes: a client this server cannot pin fails here
        warm_up()
        try:
            yield
        finally:
            st.viewers.close_all()
            if st.live is not None and st.live.active:
                st.live.stop()
            if st.emulator is not None:
                st.emulator.stop()
            jobs.shutdown()
            st.import_pool.shutdown(wait=False, cancel_futures=True)
            db.dispose()

    docs = {} if settings.dev_docs else {"docs_url": None, "redoc_url": None}
    app = FastAPI(title="gaitdash", version="0.1.0", lifespan=lifespan, **docs,  # type: ignore[arg-type]
                  description="Gait sessions from the seven-module MARG suit: upload, analyse "
                              "with the double-stage fusion, read series and agreement.")
    install_error_handlers(app)
    app.add_middleware(SecurityHeaders)
    from app.routers import health, live, modules, sessions, subjects, viewer

    app.include_router(health.router)
    app.include_router(live.router)
    app.include_router(modules.router)
    app.include_router(subjects.router)
    app.include_router(sessions.router)
    app.include_router(viewer.router)
    from app.routers import ui
    app.include_router(ui.router)
    return app
