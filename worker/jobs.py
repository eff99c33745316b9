"""Job handlers: compute outside any transaction, return what to store inside the fenced one.

A handler is ``handler(ctx: JobContext) -> store | None`` where ``store(session)`` runs in the
transaction that also marks the job done (see :mod:`worker.loop`). Raising fails the attempt
(retried with backoff); :class:`PermanentJobError` sends the job straight to ``dead``.

The after-result seam for alerts: after the result is stored, :func:`after_result` calls
``app.db.alerts_hook.after_result(session, passage, result_row)`` if that module exists, and
every hook registered with :func:`app.db.results.register_after_result`. They run in a
SAVEPOINT of the job's transaction: a failing hook is logged and rolled back alone, the
result is still stored (alerts can be re-evaluated later, a lost result cannot).
"""

from __future__ import annotations

import importlib
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Crossing, Passage
from app.db.models import PassageResult as ResultRow
from app.db.results import run_after_result_hooks, store_result

if TYPE_CHECKING:
    from worker.loop import JobContext, StoreFn

log = logging.getLogger("crossmon.worker")


class PermanentJobError(RuntimeError):
    """Retrying cannot help (e.g. the raw file is missing): the job goes dead at once."""


def _settings(ctx: JobContext) -> Any:
    from app.config import Settings, get_settings

    if "settings" not in ctx.resources:
        settings = get_settings()
        if ctx.config.store_dir:
            settings = Settings(
                **{**settings.model_dump(), "store_dir": Path(ctx.config.store_dir)}
            )
        ctx.resources["settings"] = settings
    return ctx.resources["settings"]


def _store(ctx: JobContext) -> Any:
    if "store" not in ctx.resources:
        from app.storage import get_store

        ctx.resources["store"] = get_store(_settings(ctx))
    return ctx.resources["store"]


def _references(ctx: JobContext, crossing_code: str) -> Any:
    """Reference set for a crossing: its active labelled references in the database, else
    ``<data_dir>/references/<code>/`` or ``.../references/``; None (speed estimated, no train
    type) when neither has any.

    The database set is built from the stored raw files and cached per crossing under
    ``references.labels_version`` (one small query per job; a label added or deactivated
    changes it, so the next job rebuilds). The directory is loaded once per worker process.
    """
    from app.db import references as refs_repo

    cache: dict[Any, Any] = ctx.resources.setdefault("references", {})
    cached = cache.get(("db", crossing_code))
    labels = None
    with ctx.reading() as session:  # version and labels from one snapshot
        version = refs_repo.labels_version(session, crossing_code)
        if version is not None and (cached is None or cached[0] != version):
            labels = refs_repo.active_labels(session, crossing_code)
    if version is not None:
        if labels is not None:
            try:
                refs = refs_repo.build_reference_set(labels, _store(ctx))
                if refs.skipped:
                    log.warning("references of %s skipped: %s", crossing_code, refs.skipped)
            except Exception as exc:  # unusable labels must not stop processing
                log.warning("labelled references of %s unusable: %s", crossing_code, exc)
                refs = None
            cached = cache[("db", crossing_code)] = (version, refs)
        if cached[1] is not None:
            return cached[1]
    if crossing_code in cache:
        return cache[crossing_code]
    root = Path(_settings(ctx).data_dir) / "references"
    refs = None
    for candidate in (root / crossing_code, root):
        if candidate.is_dir() and any(f.is_file() for f in candidate.iterdir()):
            try:
                from app.processing.identification import load_reference_dir

                refs = load_reference_dir(candidate)
                break
            except Exception as exc:  # a bad reference dir must not stop processing
                log.warning("references in %s unusable: %s", candidate, exc)
    cache[crossing_code] = refs
    return refs


def after_result(session: Session, passage_id: int, row: ResultRow) -> None:
    """Run the alert seam (see module docstring) in a savepoint; log and continue on error."""
    try:
        alerts_hook = importlib.import_module("app.db.alerts_hook")
    except ModuleNotFoundError:
        alerts_hook = None
    try:
        with session.begin_nested():
            if alerts_hook is not None and hasattr(alerts_hook, "after_result"):
                passage = session.get(Passage, passage_id)
                alerts_hook.after_result(session, passage, row)
            run_after_result_hooks(session, passage_id, row)
    except Exception:
        log.exception("after-result hook failed for passage %s (result kept)", passage_id)


def beta_prior(
    session: Session, crossing_id: int, recorded_at: Any, settings: Any
) -> tuple[float, float] | None:
    """Prior (mean, std) of the basin beta, 1/m, for a passage of ``crossing_id`` recorded at
    ``recorded_at``: :func:`app.processing.basin.pool_beta` of the own betas of the
    crossing's earlier "ok" results within ``settings.beta_prior_window_days``
    (:func:`app.db.track_history.earlier_betas`), or None when fewer than
    ``settings.beta_prior_min_passages`` exist (0 disables). One small query."""
    from app.db.track_history import earlier_betas
    from app.processing.basin import pool_beta

    need = int(settings.beta_prior_min_passages)
    if need <= 0:
        return None
    betas = earlier_betas(
        session, crossing_id, recorded_at, window_days=settings.beta_prior_window_days
    )
    if len(betas) < need:
        return None
    # newest first (earlier_betas' order): on a track whose fits scatter beyond their noise
    # pool_beta keeps only the newest few
    mean, std = pool_beta([b for b, _ in betas], [s for _, s in betas])
    return (mean, std) if mean > 0 and std > 0 else None


def analyse(ctx: JobContext) -> StoreFn:
    """The ``analyse`` job: raw file -> ``read_passage`` -> ``analyse_passage`` -> results.

    The basin beta prior from the crossing's earlier passages (:func:`beta_prior`) is read in
    the same read-only snapshot as the passage, before anything is stored, so a retry just
    reads again; the prior used is recorded in the result's ``params["basin_beta_prior"]``.
    """
    from app.processing.passage_file import PassageFileError, read_passage
    from app.processing.pipeline import analyse_passage

    job = ctx.job
    settings = _settings(ctx)
    prior = None
    with ctx.reading() as session:
        row = session.execute(
            select(
                Passage.storage_key,
                Passage.fs_hz,
                Passage.file_metadata,
                Passage.crossing_id,
                Passage.recorded_at,
                Crossing.code,
            )
            .join(Crossing, Crossing.id == Passage.crossing_id)
            .where(Passage.id == job.passage_id)
        ).first()
        if row is not None:
            prior = beta_prior(session, row.crossing_id, row.recorded_at, settings)
    if row is None:
        raise PermanentJobError(f"passage {job.passage_id} does not exist")
    try:
        data = _store(ctx).get(row.storage_key)
    except KeyError as exc:
        raise PermanentJobError(f"raw file {row.storage_key} missing from the store") from exc
    try:
        recording = read_passage(data, fs_hz=row.fs_hz, max_duration_s=settings.max_duration_s)
    except PassageFileError as exc:  # it was accepted at upload: a parser change, not bad luck
        raise PermanentJobError(f"{exc.code}: {exc}") from exc
    # Like `crossmon analyze FILE` (with `--beta-prior` set to the prior recorded in the
    # result's params): the same file gives the same result through the service.
    # (A speed in the file's metadata is not taken as "given"; labelled reference files carry
    # their true speed there, which would bypass identification.)
    result = analyse_passage(recording, references=_references(ctx, row.code), beta_prior=prior)

    def store(session: Session) -> None:
        stored = store_result(session, job.passage_id, result, job_id=job.id)
        after_result(session, job.passage_id, stored)

    return store


def warm_up() -> None:
    """Import the pipeline and the alert hook once at worker start, so the first job's time
    (and lease) is not spent importing scipy and pandas."""
    import contextlib

    import app.processing.passage_file
    import app.processing.pipeline  # noqa: F401

    with contextlib.suppress(ModuleNotFoundError):
        importlib.import_module("app.db.alerts_hook")


# Stable job names (``jobs.kind``) and their handlers.
HANDLERS = {"analyse": analyse}


def run_job(ctx: JobContext) -> StoreFn | None:
    """The default handler: dispatch on ``jobs.kind``; an unknown kind is dead at once."""
    handler = HANDLERS.get(ctx.job.kind)
    if handler is None:
        raise PermanentJobError(f"unknown job kind {ctx.job.kind!r} (known: {sorted(HANDLERS)})")
    return handler(ctx)
