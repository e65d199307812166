"""Where the suite's data files live: ``reproductions/`` holds the specs, the paper's numbers and
the zoo's shipped policies and manifest.

From a source checkout (``pip install -e .``, tox, CI) that is the checkout's own directory.
A non-editable install does not carry it, so then ``$SPOT_REPRODUCTIONS`` or ``./reproductions``
(run from a checkout) is used.
"""
from __future__ import annotations

import os
from pathlib import Path


def reproductions_dir() -> Path:
    if os.environ.get("SPOT_REPRODUCTIONS"):
        return Path(os.environ["SPOT_REPRODUCTIONS"])
    source = Path(__file__).resolve().parents[1] / "reproductions"
    return source if source.is_dir() else Path.cwd() / "reproductions"


REPRODUCTIONS = reproductions_dir()
