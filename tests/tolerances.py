"""The acceptance tolerances of the Table 1 test (issue 2), in one place."""

from identify.hinge import TABLE1


def table1_errors(row, truth, *, absolute_position=True):
    """Violations of the tolerances for one fitted row against its truth."""
    gap = truth["s2"] - truth["s1"]
    p = row.params
    bad = []

    def rel(name, tol):
        e = abs(p[name] - truth[name]) / abs(truth[name])
        if e > tol:
            bad.append(f"{name}={p[name]:.5g} vs {truth[name]:.5g} ({100 * e:.1f} % > {100 * tol:.0f} %)")

    rel("K1", 0.03)
    rel("K3", 0.03)
    rel("K2", 0.05)
    rel("Fc", 0.10)
    rel("C1", 0.20)
    fit_gap = p["s2"] - p["s1"]
    if abs(fit_gap - gap) > 0.03 * gap:
        bad.append(f"gap {fit_gap:.5f} vs {gap:.5f}")
    if absolute_position:
        for s in ("s1", "s2"):
            if abs(p[s] - truth[s]) > 0.03 * gap:
                bad.append(f"{s}={p[s]:.5f} vs {truth[s]:.5f}")
        if abs(p["P"] - truth["P"]) > 0.10 * truth["Fc"]:
            bad.append(f"P={p['P']:.4f} vs {truth['P']:.4f}")
    return bad


def check_report(report, *, absolute_position=True):
    problems = []
    assert len(report.per_frequency) == 4, [r.frequency_hz for r in report.per_frequency]
    for row in report.per_frequency:
        f = min(TABLE1, key=lambda k: abs(k - row.frequency_hz))
        assert abs(row.frequency_hz - f) < 1e-3 * f, row.frequency_hz
        for b in table1_errors(row, TABLE1[f], absolute_position=absolute_position):
            problems.append(f"{f:g} Hz: {b}")
    assert not problems, "\n".join(problems)
