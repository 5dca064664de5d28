"""``identify explain``: the search (search.py), what it says (output.py),
the response-level check (response.py) and the report (report.py).

The names importers use are exported here; the report is imported when
first asked for (it carries the figures and matplotlib).
"""

from __future__ import annotations

from typing import Any

from ..physics.delay import MIN_DELAY_SAMPLES
from .output import build, physics_name, summary
from .response import response_nrmse
from .search import MAX_P, MIN_GAIN, Model, Result, explain, model_from_file

__all__ = ["MAX_P", "MIN_DELAY_SAMPLES", "MIN_GAIN", "Model", "Result", "build", "explain",
           "model_from_file", "physics_name", "response_nrmse", "summary", "write_report"]


def __getattr__(name: str) -> Any:
    if name == "write_report":
        from .report import write_report
        return write_report
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
