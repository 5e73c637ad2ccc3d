"""The FastAPI application: lifespan resources, middleware, error shape and routers.

``create_app(settings)`` is the one entry point (the CLI, the tests and the ASGI server
all use it). At start it opens the database, applies the Alembic migrations, imports the
decision-matrix prior into a store without demonstrations (``import_prior``), loads
the seam detectors named in the settings, and builds the garment segmenter they select
(``coverage_service.Segmentation``).
"""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from anyio import to_thread
from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from sqlalchemy.orm import sessionmaker

from service import __version__
from service.api import docs, problems
from service.api.coverage_service import Segmentation
from service.api.middleware import Metrics, RequestContextMiddleware
from service.api.routes import (
    coverage,
    grasp,
    matrix,
    ops,
    reach,
    seams,
    stats,
    step_images,
    trials,
)
from service.api.security import parse_keys
from service.dashboard.router import router as dashboard_router
from service.db import migrate
from service.db.engine import make_engine
from service.settings import Settings

log = logging.getLogger("sis")

ROUTERS = [
    ops.router,
    trials.router,
    matrix.router,
    stats.router,
    grasp.router,
    seams.router,
    coverage.router,
    reach.router,
    step_images.router,
    dashboard_router,
]


def load_pipeline(settings: Settings):
    """The SFEM pipeline when any detector is configured, else None (image endpoints answer 503)."""
    if not (settings.sle_model or settings.scd1_model or settings.scd2_model):
        return None
    from service.api.perception import pipeline_from_settings

    return pipeline_from_settings(settings)


def import_prior(settings: Settings, engine) -> int:
    """Import the U_init prior (``settings.matrix_prior``) into a store without demonstrations.

    Returns the trials imported (0: no prior file, or the store already holds human
    trials). Trial ids make a concurrent start of another replica harmless: whichever
    commits second rolls back and serves on. A prior that cannot be read stops the start.
    """
    folder = settings.model_path(settings.matrix_prior)
    path = folder / "trials.json" if folder is not None else None
    if path is None or not path.is_file():
        return 0
    from sqlalchemy import func, select
    from sqlalchemy.exc import IntegrityError
    from sqlalchemy.orm import Session

    from service.db.models import Trial
    from service.db.trials_file import import_trials, read_trials_file

    content = read_trials_file(path)
    with Session(engine) as session:
        held = session.scalar(
            select(func.count()).select_from(Trial).where(Trial.source == "human")
        )
        if held:
            return 0
        try:
            imported, _ = import_trials(session, content)
            session.commit()
        except IntegrityError:  # another replica imported the same trials meanwhile
            session.rollback()
            return 0
    log.info("imported the decision-matrix prior %s: %d demonstration(s)", path, imported)
    return imported


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    api_keys = parse_keys(settings.api_keys)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        # blocking work of requests runs on this many threads; the pool has a connection for each
        to_thread.current_default_thread_limiter().total_tokens = settings.worker_threads
        engine = make_engine(
            settings.resolved_database_url,
            schema=settings.database_schema,
            busy_timeout_ms=settings.sqlite_busy_timeout_ms,
            pool_size=settings.database_pool_size,
            max_overflow=settings.database_max_overflow,
            pool_timeout=settings.database_pool_timeout_s,
        )
        migrate.upgrade(engine)
        import_prior(settings, engine)
        app.state.engine = engine
        app.state.sessionmaker = sessionmaker(engine, expire_on_commit=False)
        try:
            app.state.pipeline = load_pipeline(settings)
        except Exception as exc:  # a broken model folder: serve on, say so in /readyz and 503s
            from service.sfem.runtime import ModelLoadError

            if not isinstance(exc, ModelLoadError):
                raise
            log.error("seam detectors not loaded: %s", exc)
            app.state.pipeline_error = str(exc)
        app.state.segmentation = Segmentation.from_settings(settings)
        log.info("SIS %s ready on %s", __version__, engine.url.render_as_string(hide_password=True))
        try:
            yield
        finally:
            engine.dispose()

    app = FastAPI(
        title="SIS",
        version=__version__,
        description="Seam-informed grasp selection for T-shirt unfolding (SFEM + DMIM).",
        lifespan=lifespan,
        docs_url=None,  # served offline by service.api.docs
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.api_keys = api_keys
    app.state.metrics = Metrics()
    app.state.pipeline = None
    app.state.pipeline_error = None
    problems.install(app)
    docs.install(app)
    for router in ROUTERS:
        app.include_router(router)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["*"],
            allow_headers=["*"],
        )
    app.add_middleware(
        RequestContextMiddleware,
        max_body_bytes=settings.max_upload_bytes,
        metrics=app.state.metrics,
        body_timeout_s=settings.body_timeout_s,
    )
    return app
