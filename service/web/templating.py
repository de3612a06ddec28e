"""The participant pages' Jinja2 environment.

Autoescaping is on for every template, whatever its file name (``select_autoescape`` would
only cover ``.html``), because every page shows researcher-written study texts and
participant-supplied ids. User text is only ever passed as template *data*, never as a template,
and nothing in ``templates/`` marks such data ``|safe``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import jinja2
from starlette.templating import Jinja2Templates

__all__ = ["STATIC_DIR", "TEMPLATES_DIR", "get_templates"]

_PROJECT_ROOT = Path(__file__).resolve().parents[2]
TEMPLATES_DIR = _PROJECT_ROOT / "templates"
STATIC_DIR = _PROJECT_ROOT / "static"


def _build_environment(directory: Path) -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(directory),
        autoescape=True,
        # A template that names a variable the view did not pass fails loudly in tests
        # instead of rendering an empty string on a participant's screen.
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )


@lru_cache(maxsize=1)
def get_templates() -> Jinja2Templates:
    """The shared ``Jinja2Templates``, built on first use (nothing happens at import time)."""
    return Jinja2Templates(env=_build_environment(TEMPLATES_DIR))
