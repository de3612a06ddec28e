"""Which function runs which kind of job."""

from __future__ import annotations

from service.jobs.runner import JobHandler

__all__ = ["TRAIN", "default_handlers"]

TRAIN = "train"


def default_handlers() -> dict[str, JobHandler]:
    # Imported on use: the training pipeline pulls scikit-learn, which a web process that never
    # trains need not load at start.
    from service.modeling.training import train_job_handler

    return {TRAIN: train_job_handler}
