"""Change of the hinge across a campaign: each parameter of one Table 1 row
(default the average row) against the date, the run index or a metadata
key, and a stated test of change.

- Numeric axis (date, run index, temperature_c, ...): weighted least squares
  y = a + b x, weights 1/stderr^2, with the residual scale estimated from
  the scatter (so a bootstrap error that is too small or too large does not
  make or hide a trend); t = b / se(b), two-sided p from Student's t with
  n - 2 degrees of freedom.  "change" is b times the span of x.
- Text axis (a hinge build, a specimen): the weighted mean of each group and
  a one-way ANOVA F test of equal means (needs two runs in some group); the
  "step" is the difference between the last group and the first.

A parameter with p <= ALPHA is a finding ``parameter_drift`` across runs
(``identify explain`` finds drift within one run).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime

import numpy as np
from scipy import stats

from ..errors import RecordingError

TREND_PARAMETERS = ("K1", "K2", "K3", "gap", "s1", "s2", "C1", "Fc", "P")
ALPHA = 0.01


@dataclass
class Axis:
    name: str
    values: list          # one per run: float for a numeric axis, str for groups
    numeric: bool
    label: str


def _days(dates):
    try:
        ts = [datetime.fromisoformat(str(d).replace("Z", "+00:00")) for d in dates]
    except (TypeError, ValueError):
        return None
    t0 = min(ts)
    return [(t - t0).total_seconds() / 86400.0 for t in ts]


def _column_for(table: dict, key: str) -> str | None:
    for name in (key, f"meta.{key}", f"plan.{key}"):
        if name in table:
            return name
    return None


def runs_of(table: dict, row: str) -> dict:
    """The table's rows for one Table 1 row of the runs that succeeded."""
    n = len(table.get("run_index", []))
    keep = [i for i in range(n) if table["status"][i] == "ok" and table.get("row", [None] * n)[i] == row]
    if not keep:
        rows = sorted({r for r, s in zip(table.get("row", []), table.get("status", [])) if s == "ok" and r})
        raise RecordingError("--row", f"no successful run has a row {row!r}"
                             + (f" (rows: {', '.join(rows)})" if rows else " (no successful fit in the table)"))
    return {k: [v[i] for i in keep] for k, v in table.items()}


def axis_of(runs: dict, by: str | None) -> Axis:
    if by in (None, "date"):
        days = _days(runs.get("date", [None]))
        if days is not None and len(set(days)) > 1:
            return Axis("date", days, True, "days since the first run")
        if by == "date":
            raise RecordingError("--by", "date: the runs carry no usable start_time (or all the same)")
        by = "run"
    if by in ("run", "run_index"):
        return Axis("run_index", [float(v) for v in runs["run_index"]], True, "run index")
    col = _column_for(runs, by)
    if col is None:
        keys = sorted(k for k in runs if k.startswith(("meta.", "plan.")))
        raise RecordingError("--by", f"{by!r} is not a column of the table "
                                     f"(expected date, run or a metadata key: {', '.join(keys) or 'none'})")
    vals = runs[col]
    if any(v is None for v in vals):
        raise RecordingError("--by", f"{by!r} is missing in {sum(v is None for v in vals)} run(s)")
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return Axis(col, [float(v) for v in vals], True, by)
    return Axis(col, [str(v) for v in vals], False, by)


def weighted_trend(x, y, se) -> dict:
    x, y, se = map(lambda a: np.asarray(a, float), (x, y, se))
    ok = np.isfinite(x) & np.isfinite(y)
    x, y, se = x[ok], y[ok], se[ok]
    n = len(x)
    if n < 3 or np.ptp(x) == 0:
        return {"n": int(n), "p_value": math.nan}
    good = np.isfinite(se) & (se > 0)
    w = np.where(good, 1.0 / np.where(good, se, 1.0) ** 2, 0.0)
    if not good.all():
        w = np.ones(n)  # no usable errors: ordinary least squares
    A = np.column_stack([np.ones(n), x])
    W = A * w[:, None]
    cov = np.linalg.inv(A.T @ W)
    coef = cov @ (W.T @ y)
    r = y - A @ coef
    scale = float(np.sum(w * r ** 2) / (n - 2))
    se_b = math.sqrt(cov[1, 1] * scale)
    t = coef[1] / se_b if se_b > 0 else math.inf
    p = float(2 * stats.t.sf(abs(t), n - 2))
    span = float(np.ptp(x))
    mean = float(np.average(y, weights=w))
    return {"n": int(n), "test": "weighted linear regression, t test of the slope", "intercept": float(coef[0]),
            "slope": float(coef[1]), "slope_stderr": se_b, "t": float(t), "p_value": p,
            "change": float(coef[1] * span), "change_stderr": se_b * span,
            "change_rel": float(coef[1] * span / mean) if mean else math.nan,
            "reduced_chi2": scale}


def group_step(groups, y, se) -> dict:
    y, se = np.asarray(y, float), np.asarray(se, float)
    names = list(dict.fromkeys(groups))
    means = {}
    samples = []
    for g in names:
        idx = [i for i, v in enumerate(groups) if v == g and np.isfinite(y[i])]
        yy, ss = y[idx], se[idx]
        w = 1 / ss ** 2 if np.all(np.isfinite(ss) & (ss > 0)) else np.ones(len(idx))
        m = float(np.average(yy, weights=w)) if len(idx) else math.nan
        spread = float(np.std(yy, ddof=1) / math.sqrt(len(idx))) if len(idx) > 1 else math.nan
        means[g] = {"n": len(idx), "mean": m, "stderr": spread}
        samples.append(yy)
    out = {"test": "one-way ANOVA F test of equal group means", "groups": means, "p_value": math.nan}
    if len(names) >= 2 and any(len(s) > 1 for s in samples) and all(len(s) for s in samples):
        f, p = stats.f_oneway(*samples)
        out.update(F=float(f), p_value=float(p))
    if len(names) >= 2:
        a, b = means[names[0]], means[names[-1]]
        out.update(step=b["mean"] - a["mean"], step_stderr=math.hypot(a["stderr"], b["stderr"]),
                   step_from=names[0], step_to=names[-1])
    return out


def trend(table: dict, *, by=None, row="average") -> dict:
    runs = runs_of(table, row)
    ax = axis_of(runs, by)
    out = {"by": ax.name, "axis": ax.label, "row": row, "n_runs": len(ax.values), "alpha": ALPHA,
           "x": ax.values, "run_index": runs["run_index"], "parameters": {}, "findings": []}
    for p in TREND_PARAMETERS:
        if p not in runs:
            continue
        y, se = runs[p], runs.get(f"{p}_stderr", [math.nan] * len(runs[p]))
        res = weighted_trend(ax.values, y, se) if ax.numeric else group_step(ax.values, y, se)
        res["y"], res["stderr"] = list(map(float, y)), list(map(float, se))
        out["parameters"][p] = res
        if math.isfinite(res.get("p_value", math.nan)) and res["p_value"] <= ALPHA:
            f = {"physics": "parameter_drift", "parameter": p, "against": ax.label, "p_value": res["p_value"],
                 "test": res["test"]}
            if ax.numeric:
                f.update(change=res["change"], change_rel=res["change_rel"])
            else:
                f.update(step=res.get("step"), step_from=res.get("step_from"), step_to=res.get("step_to"))
            out["findings"].append(f)
    return out


def summary(d: dict) -> str:
    lines = [f"identify trend: {d['n_runs']} run(s), row {d['row']!r}, against {d['axis']}; "
             f"change is significant at p <= {d['alpha']:g}"]
    for p, r in d["parameters"].items():
        if "slope" in r:
            lines.append(f"  {p:>4}: change {r['change']:+.4g} +- {r['change_stderr']:.2g} over the campaign "
                         f"({100 * r['change_rel']:+.1f} %), p = {r['p_value']:.3g}")
        elif "step" in r:
            lines.append(f"  {p:>4}: step {r['step']:+.4g} +- {r['step_stderr']:.2g} from {r['step_from']} "
                         f"to {r['step_to']}, F test p = {r['p_value']:.3g}")
        else:
            lines.append(f"  {p:>4}: too few runs for a test")
    if d["findings"]:
        lines.append("parameter_drift across runs: " + ", ".join(f["parameter"] for f in d["findings"]))
    else:
        lines.append("no significant change across the runs")
    return "\n".join(lines)


def trend_figures(d: dict, out_dir) -> list:
    import matplotlib
    matplotlib.use("Agg")
    from pathlib import Path

    import matplotlib.pyplot as plt

    from ..figures import save_figure
    out = []
    x = d["x"]
    for p, r in d["parameters"].items():
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        if all(isinstance(v, (int, float)) for v in x):
            xx = np.asarray(x, float)
            ax.errorbar(xx, r["y"], yerr=r["stderr"], fmt="o", ms=4, capsize=2, label="runs (± 1 s.e.)")
            if "slope" in r:
                line = np.array([xx.min(), xx.max()])
                ax.plot(line, r["intercept"] + r["slope"] * line, "r-",
                        label=f"weighted fit, p = {r['p_value']:.2g}")
        else:
            names = list(dict.fromkeys(x))
            pos = [names.index(v) for v in x]
            ax.errorbar(pos, r["y"], yerr=r["stderr"], fmt="o", ms=4, capsize=2, label="runs (± 1 s.e.)")
            ax.set_xticks(range(len(names)), names)
            g = r.get("groups", {})
            ax.plot(range(len(names)), [g[n]["mean"] for n in names], "r_", ms=30,
                    label=f"group means, F test p = {r['p_value']:.2g}")
        ax.set_xlabel(d["axis"])
        ax.set_ylabel(p)
        ax.set_title(f"{p} across the campaign ({d['row']} row)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        target = Path(out_dir) / f"trend_{p}.png"
        save_figure(fig, target, dpi=100)
        out.append(target)
    return out
