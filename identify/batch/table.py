"""The campaign table: a row per run and Table 1 row, built from the
per-run result files (never from memory, so a table after a killed batch
holds every finished run).

Columns: ``run_index``, ``path``, ``sha256``, ``status`` ("ok"/"failed"),
``reason``; for ``fit`` the Table 1 row (``row``: "<f> Hz", "average",
"all sine"; ``frequency_hz``, ``nrmse``, ``n_samples``, ``n_cycles``) with
every parameter, ``<P>_stderr``, ``<P>_ci95_lo``, ``<P>_ci95_hi`` and the
gap width ``gap`` = s2 - s1; for ``explain`` the final model's parameters
(``final.<name>``), its NRMSE and the findings; then the provenance: the
run's metadata (``date``, ``meta.*``, ``plan.*``, ``sensor.*``,
``instrument.*``), ``product_version``, ``do``, ``options`` (JSON),
``worker``, ``elapsed_s`` and ``result_file``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..hinge import PARAMETER_NAMES

TABLE_NAME = "campaign"


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def fit_rows(result: dict) -> list[dict]:
    rows = []
    parts = [(r, "frequency") for r in result.get("per_frequency", [])]
    parts += [(result["average"], "average"), (result["all_sine"], "all_sine")]
    for r, kind in parts:
        d = {"row": {"average": "average", "all_sine": "all sine"}.get(kind)
             or f"{_num(r.get('frequency_hz')):.4g} Hz",
             "row_kind": kind, "frequency_hz": _num(r.get("frequency_hz")),
             "nrmse": _num(r.get("nrmse")), "n_samples": r.get("n_samples"),
             "n_cycles": r.get("n_cycles")}
        se = r.get("stderr") or {}
        ci = r.get("ci95") or {}
        for p in PARAMETER_NAMES:
            d[p] = _num(r.get(p))
            d[f"{p}_stderr"] = _num(se.get(p))
            lo, hi = (ci.get(p) or (math.nan, math.nan))
            d[f"{p}_ci95_lo"], d[f"{p}_ci95_hi"] = _num(lo), _num(hi)
        d["gap"] = d["s2"] - d["s1"]
        # The break points' errors are taken as independent: an upper bound
        # when s1 and s2 move together, as they do with an offset.
        d["gap_stderr"] = math.hypot(d["s1_stderr"], d["s2_stderr"])
        rows.append(d)
    units = result.get("units") or {}
    for d in rows:
        d["units_K1"] = units.get("K1")
        d["warnings"] = "; ".join(result.get("warnings") or [])
    return rows


def explain_rows(result: dict) -> list[dict]:
    final = result.get("final") or {}
    d = {"row": "final", "row_kind": "explain", "nrmse": _num(final.get("nrmse")),
         "nrmse_heldout": _num(final.get("nrmse_heldout")),
         "baseline_nrmse": _num((result.get("baseline") or {}).get("nrmse")),
         "findings": ", ".join(f["physics"] for f in result.get("findings", [])),
         "terms": ", ".join(final.get("terms") or [])}
    for k, v in (final.get("parameters") or {}).items():
        d[f"final.{k}"] = _num(v)
    for f in result.get("findings", []):
        for k, v in (f.get("parameters") or {}).items():
            if isinstance(v, (int, float)):
                d[f"{f['physics']}.{k}"] = float(v)
    return [d]


def rows_of(index: int, path: str, res: dict, result_file: str, product_version: str) -> list[dict]:
    base = {"run_index": index, "path": path, "sha256": res.get("sha256"),
            "status": res.get("status"), "reason": res.get("reason", "")}
    body: list[dict] = [{}]
    if res.get("status") == "ok":
        r = res.get("result") or {}
        if res["do"] == "fit":
            body = fit_rows(r)
        elif res["do"] == "explain":
            body = explain_rows(r)
        else:
            body = [{"row": "map", "row_kind": "map", "files": ", ".join(res.get("figures", []))}]
    tail = dict(res.get("provenance") or {})
    tail.update(product_version=product_version, do=res.get("do"),
                options=json.dumps(res.get("options"), sort_keys=True), worker=res.get("worker"),
                elapsed_s=_num(res.get("elapsed_s")), result_file=result_file,
                figures=", ".join(res.get("figures", [])))
    return [{**base, **b, **tail} for b in body]


def _column_type(values):
    vals = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if vals and all(isinstance(v, bool) for v in vals):
        return "bool"
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return "float" if any(isinstance(v, float) for v in vals) or not vals else "int"
    return "str"


def normalise(rows: list[dict]) -> dict:
    """Columns of one type each (metadata keys differ between runs, and a
    key may be a number in one run file and text in another)."""
    names: list[str] = []
    for r in rows:
        names.extend(k for k in r if k not in names)
    cols: dict[str, list] = {}
    for n in names:
        vals = [r.get(n) for r in rows]
        kind = _column_type(vals)
        if kind == "float":
            cols[n] = [math.nan if v is None else float(v) for v in vals]
        elif kind == "int":
            cols[n] = [None if v is None else int(v) for v in vals]
        elif kind == "bool":
            cols[n] = [None if v is None else bool(v) for v in vals]
        else:
            cols[n] = [None if v is None else (v if isinstance(v, str) else json.dumps(v))
                       for v in vals]
    return cols


def write_table(out_dir: Path, rows: list[dict]) -> list[Path]:
    """``campaign.parquet`` and ``campaign.csv``, each written whole."""
    import pyarrow as pa
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    from ..atomic import write_atomic
    table = pa.table(normalise(rows)) if rows else pa.table({"run_index": pa.array([], pa.int64())})
    out_dir = Path(out_dir)
    pq_path = write_atomic(out_dir / f"{TABLE_NAME}.parquet",
                           lambda tmp: pq.write_table(table, str(tmp)), make_parents=True)
    csv_path = write_atomic(out_dir / f"{TABLE_NAME}.csv",
                            lambda tmp: pcsv.write_csv(table, str(tmp)), make_parents=True)
    return [pq_path, csv_path]


def read_table(out_dir: Path):
    """The campaign table as a dict of column lists."""
    import pyarrow.parquet as pq
    return pq.read_table(str(Path(out_dir) / f"{TABLE_NAME}.parquet")).to_pydict()
