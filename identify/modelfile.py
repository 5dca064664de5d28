"""Checks on a model file's numbers before a model is built from them, so a
NaN, a text where a number belongs or break points in the wrong order are
one line naming the key, not a failure deep in the fit."""

from __future__ import annotations

import math

from .errors import RecordingError


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_number(path, key, v):
    if not _is_number(v):
        raise RecordingError(path, f"model parameter {key!r} is {v!r}, expected a number")
    if not math.isfinite(v):
        raise RecordingError(path, f"model parameter {key!r} is {v!r}, expected a finite number")


def check_model(path, d: dict) -> None:
    """``d``: the model object (after taking an explain JSON's "final")."""
    p = d["parameters"]
    if not isinstance(p, dict):
        raise RecordingError(path, f"model 'parameters' is {type(p).__name__}, expected an object")
    for key, v in p.items():
        _check_number(path, key, v)
    terms = d.get("terms")
    if terms is not None and not (isinstance(terms, list) and all(isinstance(t, str) for t in terms)):
        raise RecordingError(path, "model 'terms' must be a list of term names")
    nl = d.get("nonlinear_parameters", {})
    if not isinstance(nl, dict):
        raise RecordingError(path, "model 'nonlinear_parameters' must be an object")
    for key, v in nl.items():
        if isinstance(v, dict):
            for k2, v2 in v.items():
                _check_number(path, f"{key}.{k2}", v2)
        elif isinstance(v, list):
            for v2 in v:
                _check_number(path, key, v2)
        else:
            _check_number(path, key, v)
    if "s1" in p and "s2" in p and not p["s1"] < p["s2"]:
        raise RecordingError(path, f"model break points need s1 < s2, got s1={p['s1']!r}, s2={p['s2']!r}")
    fp = nl.get("freeplay")
    if isinstance(fp, list) and (len(fp) != 2 or not fp[0] < fp[1]):
        raise RecordingError(path, f"model 'freeplay' must be [s1, s2] with s1 < s2, got {fp!r}")
    if "J" in p and p["J"] < 0:
        raise RecordingError(path, f"model inertia J is {p['J']!r}, expected >= 0")


def read_model_file(path, what: str = "model file") -> dict:
    """The model object of a JSON model file (``identify fit --model-out``,
    the ``final`` entry of ``identify explain --json``, or one written by
    hand), checked; one-line :class:`RecordingError` otherwise."""
    import json
    from pathlib import Path

    try:
        d = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise RecordingError(path, f"{what} not found") from None
    except (OSError, ValueError) as e:
        raise RecordingError(path, f"not a JSON model file ({e})") from None
    if isinstance(d, dict) and "final" in d:
        d = d["final"]
    if not isinstance(d, dict) or "parameters" not in d:
        raise RecordingError(path, "model file needs a 'parameters' object")
    check_model(path, d)
    return d
