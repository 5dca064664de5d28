"""The per-run result files: where each goes, writing one whole, and which
runs already have one.

A run's result lives in ``RESULTS_DIR/runs/<sha256[:16]>-<options key>.json``
(its figures in the folder of the same name), named by the file's content
and the options, not by its path: a file moved or renamed keeps its result,
an edited file or other options get a new one.  Each is written atomically
the moment its run finishes, so killing the batch loses no finished run.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

from ..atomic import write_atomic, write_text_atomic

RUNS = "runs"


def result_stem(sha256: str, opt_key: str) -> str:
    return f"{sha256[:16]}-{opt_key}"


def result_path(out_dir: Path, sha256: str, opt_key: str) -> Path:
    return Path(out_dir) / RUNS / f"{result_stem(sha256, opt_key)}.json"


def save_result(out_dir: Path, opt_key: str, res: dict) -> Path:
    """Figures first, then the JSON: a JSON on disk means the run is done."""
    target = result_path(out_dir, res["sha256"], opt_key)
    files = res.pop("files", {}) or {}
    names = []
    if files:
        fig_dir = target.with_suffix("")
        for name, blob in files.items():
            def writer(tmp, blob=blob):
                Path(tmp).write_bytes(blob)
            write_atomic(fig_dir / name, writer, make_parents=True)
            names.append(str(Path(RUNS) / fig_dir.name / name))
    res["figures"] = names
    res["options_key"] = opt_key
    write_text_atomic(target, json.dumps(res, indent=2, default=_default) + "\n")
    return target


def _default(o):
    if isinstance(o, bytes):
        return base64.b64encode(o).decode()
    if hasattr(o, "item"):
        return o.item()
    return str(o)


def load_result(out_dir: Path, sha256: str, opt_key: str) -> dict | None:
    p = result_path(out_dir, sha256, opt_key)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # absent, or not ours: run it again


def finished(out_dir: Path, sha256: str, opt_key: str) -> bool:
    """A run with a result for this content and these options.  A failure is
    not a result: it is tried again (the file may have been fixed, the worker
    that died may not die again)."""
    res = load_result(out_dir, sha256, opt_key)
    return res is not None and res.get("status") == "ok" and res.get("options_key") == opt_key
