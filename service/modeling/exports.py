"""The labels and features CSV exports (INTERFACES.md, Files), as ``(columns, rows)``.

Both are registered in ``service.commands.export.EXPORTERS`` (the CLI and the web export share
it). Labels: those of the study's latest stored analysis run (the one its newest model was
trained on); before any training, a fresh analysis of the current responses, with the same
defaults as ``demeanor analyze``. Features: every stimulus of the study, read from the feature
cache where present and computed otherwise (not stored: an export is read-only).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

from sqlalchemy.orm import Session

from service.core.analysis import analyze, ratings_from_rows
from service.core.gait.features import FEATURE_NAMES, FEATURE_VERSION, features_from_frames
from service.db.repositories import labels as label_rows
from service.db.repositories.exports import iter_response_rows
from service.modeling.features import decode_frames

__all__ = ["FEATURE_COLUMNS", "LABEL_COLUMNS", "feature_export", "label_export"]

LABEL_COLUMNS: tuple[str, ...] = label_rows.LABEL_COLUMNS
FEATURE_COLUMNS: tuple[str, ...] = ("gait_id", "dataset", *FEATURE_NAMES)

Rows = Iterable[Mapping[str, Any]]


def _analysis_rows(result_gaits: Sequence[Any]) -> Iterator[dict[str, Any]]:
    for gait in result_gaits:
        yield {
            "gait_id": gait.gait_id,
            "dataset": gait.dataset,
            "n_raters": gait.n_raters,
            **{f"mean_{item}": gait.means[item] for item in ("submissive", "withdrawn",
                                                              "dominant", "confident")},
            "score": gait.score,
            "r": gait.r,
            "level5": gait.level5,
            "level3": gait.level3,
        }


def label_export(session: Session, slug: str) -> tuple[Sequence[str], Rows]:
    """Per-gait labels: ``gait_id,dataset,n_raters,mean_*,score,r,level5,level3``."""
    study = label_rows.study_by_slug(session, slug)
    run = label_rows.latest_analysis_run(session, study.id)
    if run is not None:
        labelled = label_rows.labelled_stimuli(session, run.id)
        return LABEL_COLUMNS, (item.label_row() for item in labelled)
    table = ratings_from_rows(iter_response_rows(session, slug), source=f"study {slug!r}")
    return LABEL_COLUMNS, _analysis_rows(analyze(table).gaits)


def feature_export(session: Session, slug: str) -> tuple[Sequence[str], Rows]:
    """The 29 features of each stimulus: ``gait_id,dataset`` then ``FEATURE_NAMES``."""
    study = label_rows.study_by_slug(session, slug)
    stimuli = label_rows.study_stimuli(session, study.id)
    cached = label_rows.cached_features(session, [s.id for s in stimuli], FEATURE_VERSION)

    def rows() -> Iterator[dict[str, Any]]:
        for stimulus in stimuli:
            values = cached.get(stimulus.id)
            if values is None:
                values = features_from_frames(decode_frames(stimulus.frames), stimulus.fps).tolist()
            yield {
                "gait_id": stimulus.gait_id,
                "dataset": stimulus.dataset,
                **dict(zip(FEATURE_NAMES, values, strict=True)),
            }

    return FEATURE_COLUMNS, rows()
