"""Saving a matplotlib figure: one helper for every figure ``identify``
writes, so each is written atomically (:mod:`identify.atomic`: complete
under its name or not there, a one-line RecordingError naming the path on
failure) and closed afterwards (long batch runs must not pile up figures)."""

from __future__ import annotations

from pathlib import Path

from .atomic import write_atomic


def save_figure(fig, path, *, dpi: float = 130, make_parents: bool = True) -> Path:
    """Write ``fig`` to ``path`` (format from its suffix, PNG without one)
    and close it, also when writing fails."""
    import matplotlib.pyplot as plt

    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    try:
        write_atomic(path, lambda tmp: fig.savefig(tmp, format=fmt, dpi=dpi),
                     make_parents=make_parents)
    finally:
        plt.close(fig)
    return path


def legend_entries(axes) -> tuple[list, list[str]]:
    """(handles, labels) of ``axes`` with each label once, in first-seen order:
    one figure legend for panels that draw the same curves."""
    handles: list = []
    labels: list[str] = []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    return handles, labels
