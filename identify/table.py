"""Table 1 as text: one row per excitation frequency, the all-sine row and
the average, with standard errors beneath each value."""

from __future__ import annotations

import math

from .hinge import PARAMETER_NAMES

_FMT = {"K1": "{:.2f}", "K2": "{:.2f}", "K3": "{:.2f}", "s1": "{:.5f}", "s2": "{:.5f}",
        "C1": "{:.4f}", "Fc": "{:.4f}", "P": "{:.4f}", "J": "{:.4e}"}


def _cell(name, value):
    if value is None or not math.isfinite(value):
        return "-"
    return _FMT[name].format(value)


def _se(value):
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:.2g}"


def format_table(report) -> str:
    units = report.units
    head = ["Frequency, Hz"] + [f"{n}, {units[n]}" for n in PARAMETER_NAMES] + ["NRMSE"]
    rows = []
    for r in report.per_frequency:
        rows.append([f"{r.frequency_hz:.3f}"] + [_cell(n, r.params[n]) for n in PARAMETER_NAMES]
                    + [f"{100 * r.nrmse:.2f} %"])
        rows.append(["  +/- (1 s.e.)"] + [_se(r.stderr.get(n)) for n in PARAMETER_NAMES] + [""])
    rows.append(["Average"] + [_cell(n, report.average[n]) for n in PARAMETER_NAMES] + [""])
    rows.append(["  +/- (1 s.e.)"] + [_se(report.average_stderr.get(n)) for n in PARAMETER_NAMES] + [""])
    a = report.all_sine
    rows.append(["All sine"] + [_cell(n, a.params[n]) for n in PARAMETER_NAMES] + [f"{100 * a.nrmse:.2f} %"])
    rows.append(["  +/- (1 s.e.)"] + [_se(a.stderr.get(n)) for n in PARAMETER_NAMES] + [""])
    width = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    line = lambda cells: "  ".join(str(c).rjust(w) for c, w in zip(cells, width))
    out = [f"Estimated parameters of the nonlinear hinge ({report.source})", line(head),
           "  ".join("-" * w for w in width)]
    out += [line(r) for r in rows]
    for w in report.warnings:
        out.append(f"warning: {w}")
    return "\n".join(out)
