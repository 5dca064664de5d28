"""What the plan does in each segment, one module per segment kind.

See :mod:`rigctl.procedures.base` for the interface.  Every module of this
package is imported here, so a new kind (``impact.py``: its plan kind and
its procedure) is one new file.
"""

from __future__ import annotations

import importlib
import pkgutil

from .base import PROCEDURES, Procedure, RunContext, SegmentResult, procedure, procedure_for

__all__ = ["PROCEDURES", "Procedure", "RunContext", "SegmentResult", "procedure", "procedure_for"]

for _m in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_m.name}")
