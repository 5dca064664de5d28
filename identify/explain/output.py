"""What ``identify explain`` says: findings with their evidence, location
and parameters, the final model, and the terminal summary."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..physics import lookup, registered
from . import search as ex


def physics_name(term: str) -> str:
    """The catalogue name a model term is reported as."""
    try:
        return lookup(term).report_name(term)
    except KeyError:
        return term


def term_parameters(term: str, model: ex.Model, rotational: bool) -> dict:
    if term == "parameter_error":
        pe = model.nl.get("parameter_error", {})
        return {"off": pe.get("off", []), "summary": pe.get("summary", ""),
                "changes": pe.get("changes", {})}
    try:
        T = lookup(term)
    except KeyError:
        return {}
    return T.parameters(term, model, rotational)


def _units(rotational):
    if rotational:
        return dict(q="rad", qd="rad/s", f="N*m")
    return dict(q="m", qd="m/s", f="N")


def where(pr: ex.Prepared, before: ex.Model, after: ex.Model) -> dict:
    """Where the added term removes misfit: by state region, segment, time
    and excitation frequency."""
    r0 = ex.residual(pr, before)
    r1 = ex.residual(pr, after)
    _res_cache.update(r0=r0, r1=r1)
    gain = r0 * r0 - r1 * r1
    q, qd = pr.ctx.stack("q"), pr.ctx.stack("qd")
    # State: which third of the position range and of |rate| gains most.
    def region(x, labels):
        edges = np.quantile(x, [0, 1 / 3, 2 / 3, 1])
        k = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, 2)
        g = np.bincount(k, gain, minlength=3)
        return labels[int(np.argmax(g))], g / max(np.sum(np.abs(g)), 1e-300)
    u = _units(pr.ctx.rotational)
    qr, _ = region(q, ["low position", "middle position", "high position"])
    vr, _ = region(np.abs(qd), ["slow", "moderate rate", "fast"])
    per_unit = np.bincount(pr.unit, gain, minlength=pr.n_units)
    share = per_unit / max(per_unit.sum(), 1e-300)
    piece_of_unit = _piece_of_unit(pr)
    top = np.argsort(share)[::-1]
    cum = np.cumsum(share[top])
    chosen = top[: int(np.searchsorted(cum, 0.5)) + 1]
    segs = sorted({int(pr.segments[piece_of_unit[k]].index) for k in chosen
                   if pr.segments[piece_of_unit[k]] is not None})
    times = [pr.ctx.pieces[piece_of_unit[k]].time_s for k in chosen]
    freqs = sorted({round(float(pr.segments[piece_of_unit[k]].frequency_hz), 3) for k in chosen
                    if pr.segments[piece_of_unit[k]] is not None
                    and np.isfinite(pr.segments[piece_of_unit[k]].frequency_hz)})
    out: dict[str, Any] = {"state": f"{qr}, {vr} ({u['q']}, {u['qd']})", "segments": segs,
           "time_s": [float(min(times)), float(max(times))], "frequency_hz": freqs}
    out["state_range"] = {"q": _gain_quantiles(q, gain), "qd": _gain_quantiles(qd, gain)}
    raw = [k for k, p in enumerate(pr.ctx.pieces) if not p.periodic]
    if raw:
        loc = locate_raw(pr, gain, raw)
        out.update(loc)
        if loc.get("time_spans_s"):
            spans = loc["time_spans_s"]
            periodic_t = [pr.ctx.pieces[piece_of_unit[k]].time_s for k in chosen
                          if pr.ctx.pieces[piece_of_unit[k]].periodic]
            lo = min([a for a, _ in spans] + periodic_t)
            hi = max([b for _, b in spans] + periodic_t)
            out["time_s"] = [float(lo), float(hi)]
    elif freqs:
        out["frequency_range_hz"] = [min(freqs), max(freqs)]
        out["frequency_basis"] = "dwell frequencies"
    return out


def _gain_quantiles(x, gain, lo=0.1, hi=0.9):
    """The range of x holding the middle 80 % of the positive improvement."""
    g = np.maximum(gain, 0.0)
    if not g.sum() > 0:
        return [float(np.min(x)), float(np.max(x))]
    o = np.argsort(x)
    c = np.cumsum(g[o]) / g.sum()
    return [float(x[o][np.searchsorted(c, lo)]), float(x[o][min(np.searchsorted(c, hi), len(o) - 1)])]


def _sample_times(pr, k):
    p = pr.ctx.pieces[k]
    idx = np.flatnonzero(p.keep)
    start = p.time_s - len(p.q) / (2 * p.rate_hz)
    return start + idx / p.rate_hz


def locate_raw(pr, gain, raw, n_windows=64, share=0.5):
    """Where in a long record (sweep, random, multisine) the improvement
    lies, from the residual itself: the time spans that hold ``share`` of
    it (windows of 1/64 of the record, best first, merged when adjacent),
    the excitation frequencies there (a sweep's instantaneous frequency) or
    the band of the residual spectrum the improvement comes from."""
    offs = np.cumsum([0] + [int(p.keep.sum()) for p in pr.ctx.pieces])
    t = np.concatenate([_sample_times(pr, k) for k in raw])
    g = np.concatenate([gain[offs[k]:offs[k + 1]] for k in raw])
    if len(t) < 10 or not np.any(g > 0):
        return {}
    t0, t1 = float(t.min()), float(t.max())
    edges = np.linspace(t0, t1, n_windows + 1)
    b = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n_windows - 1)
    gw = np.bincount(b, g, minlength=n_windows)
    total = np.sum(np.maximum(gw, 0))
    order = np.argsort(gw)[::-1]
    chosen = np.zeros(n_windows, bool)
    acc = 0.0
    for j in order:
        if gw[j] <= 0 or acc >= share * total:
            break
        chosen[j] = True
        acc += gw[j]
    spans = []
    j = 0
    while j < n_windows:
        if chosen[j]:
            k = j
            while k + 1 < n_windows and (chosen[k + 1] or (k + 2 < n_windows and chosen[k + 2])):
                k += 1
            spans.append([float(edges[j]), float(edges[k + 1])])
            j = k + 1
        else:
            j += 1
    out = {"time_spans_s": spans, "time_share": float(acc / total) if total > 0 else 0.0}
    kinds = {pr.segments[k].kind for k in raw if pr.segments[k] is not None}
    if kinds == {"sweep"}:
        fr = _sweep_frequencies(pr, raw, spans)
        if fr is not None:
            out["span_frequencies_hz"] = fr
            out["frequency_range_hz"] = [min(a for a, _ in fr), max(b for _, b in fr)]
            out["frequency_basis"] = "sweep instantaneous frequency"
            return out
    band = _residual_band(pr, raw, offs)
    if band is not None:
        out["frequency_range_hz"] = band
        out["frequency_basis"] = "band of the residual spectrum the improvement comes from"
    return out


def _sweep_frequencies(pr, raw, spans):
    """The drive's instantaneous frequency (phase slope of its analytic
    signal, smoothed) over the chosen spans."""
    from scipy.signal import hilbert
    vals = []
    for k in raw:
        p = pr.ctx.pieces[k]
        x = p.load - np.mean(p.load)
        if len(x) < 64:
            continue
        ph = np.unwrap(np.angle(hilbert(x)))
        n_w = max(16, len(x) // 200)
        f = np.gradient(ph) * p.rate_hz / (2 * np.pi)
        f = np.convolve(f, np.ones(n_w) / n_w, mode="same")
        t = p.time_s - len(x) / (2 * p.rate_hz) + np.arange(len(x)) / p.rate_hz
        for a, b in spans:
            sel = (t >= a) & (t <= b)
            sel[:n_w] = sel[-n_w:] = False
            if sel.any():
                vals.append(np.quantile(f[sel], [0.05, 0.95]))
    if not vals:
        return None
    return [[float(max(lo, 0.0)), float(hi)] for lo, hi in vals]


def _residual_band(pr, raw, offs, share=0.5):
    """The narrowest-by-quantiles band (25th to 75th percentile of the
    spectral reduction) where the residual's power falls."""
    from scipy.signal import welch
    red = None
    for k in raw:
        p = pr.ctx.pieces[k]
        r0 = _res_cache.get("r0")
        r1 = _res_cache.get("r1")
        if r0 is None:
            return None
        a, b = r0[offs[k]:offs[k + 1]], r1[offs[k]:offs[k + 1]]
        if len(a) < 64:
            continue
        nps = min(1024, len(a) // 4)
        f, P0 = welch(a, fs=p.rate_hz, nperseg=nps)
        _, P1 = welch(b, fs=p.rate_hz, nperseg=nps)
        d = np.maximum(P0 - P1, 0.0)
        red = (f, d) if red is None or len(red[0]) != len(f) else (f, red[1] + d)
    if red is None or not red[1].sum() > 0:
        return None
    f, d = red
    c = np.cumsum(d) / d.sum()
    return [float(f[np.searchsorted(c, 0.5 - share / 2)]), float(f[min(np.searchsorted(c, 0.5 + share / 2), len(f) - 1)])]


_res_cache: dict[str, np.ndarray] = {}


def where_text(w) -> str:
    """The location of a finding in one line."""
    parts = [w["state"]]
    if w.get("span_frequencies_hz"):
        parts.append("t = " + ", ".join(f"{a:.1f}..{b:.1f} s ({fa:.3g}..{fb:.3g} Hz)" for (a, b), (fa, fb)
                                        in list(zip(w["time_spans_s"], w["span_frequencies_hz"]))[:6])
                     + (" ..." if len(w["time_spans_s"]) > 6 else "")
                     + f" ({100 * w.get('time_share', 0):.0f} % of the improvement)")
    elif w.get("time_spans_s"):
        parts.append("t = " + ", ".join(f"{a:.1f}..{b:.1f} s" for a, b in w["time_spans_s"][:6])
                     + (" ..." if len(w["time_spans_s"]) > 6 else "")
                     + f" ({100 * w.get('time_share', 0):.0f} % of the improvement)")
    else:
        parts.append(f"segments {w['segments'][:12]}{'...' if len(w['segments']) > 12 else ''}")
        parts.append(f"t = {w['time_s'][0]:.1f}..{w['time_s'][1]:.1f} s")
    if w.get("frequency_range_hz"):
        lo, hi = w["frequency_range_hz"]
        parts.append(f"f = {lo:.3g}..{hi:.3g} Hz ({w.get('frequency_basis', '')})")
    elif w.get("frequency_hz"):
        parts.append(f"f = {w['frequency_hz']}")
    return "; ".join(parts)


def _piece_of_unit(pr):
    out = []
    for k, p in enumerate(pr.ctx.pieces):
        n = int(p.keep.sum())
        if p.periodic:
            out.append(k)
        else:
            nb = max(2, min(ex.BLOCKS_PER_RECORD, n // 200))
            out += [k] * nb
    return out


def evidence(trial: ex.Trial, n_units: int, params: dict, runner_up=None, *, rotational=True) -> str:
    if trial.term == "parameter_error":
        return (f"Refitting the model's own parameters lowers the held-out restoring-force error by "
                f"{100 * trial.gain:.1f} % on average over {n_units} held-out units "
                f"(sign-flip p = {trial.p:.1g}): {params['summary']}.")
    text = (f"Adding {physics_name(trial.term)} lowers the held-out restoring-force error by "
            f"{100 * trial.gain:.1f} % on average over {n_units} held-out units "
            f"(sign-flip p = {trial.p:.1g}); " + params_text(params, param_units(rotational)))
    if runner_up is not None:
        text += (f"; the closest alternative, {runner_up.term.replace(':', ' on ')}, "
                 f"explains {100 * runner_up.gain:.1f} %")
    # The term may add what its physics implies.
    return lookup(trial.term).evidence(text + ".", params)


def param_units(rotational: bool) -> dict:
    """Units of every reported parameter, rotational or translational."""
    if rotational:
        q, f, J = "rad", "N·m", "kg·m²"
    else:
        q, f, J = "m", "N", "kg"
    out = {}
    for t in registered():
        out.update({k: u.format(q=q, f=f, J=J) for k, u in t.units.items()})
    return out


def fmt_param(name, v, units) -> str:
    if isinstance(v, str):
        return f"{name} = {v}"
    if not isinstance(v, (int, float, np.floating)):
        return f"{name} = {v}"
    for t in registered():
        if name in t.formats:
            return t.formats[name](float(v))
    u = units.get(name, "")
    return f"{name} = {v:.4g}" + (f" {u}" if u else "")


def params_text(params: dict, units) -> str:
    """A finding's parameters as one line with their units (terminal, JSON
    evidence and report alike)."""
    if "summary" in params and "changes" in params:
        return params["summary"]
    p = dict(params)
    p.pop("model", None)
    head = f"{p.pop('channel')} channel: " if "channel" in p else ""
    return head + "; ".join(fmt_param(k, v, units) for k, v in p.items())


def build(result: ex.Result, *, response=None) -> dict:
    pr = result.prepared
    rot = pr.ctx.rotational
    base_r = ex.heldout_residuals(pr, result.baseline)
    carried = ex.chain_coefs(pr) | ex.nuisance_coefs(pr, result.final) | ex.nuisance_coefs(pr, result.baseline)
    out = {"baseline": {"terms": [physics_name(t) if t not in ("inertia", "offset", "linear_stiffness")
                                  else t for t in result.baseline.terms if not _carried(t)],
                        "parameters": {k: float(v) for k, v in result.baseline.coef.items()
                                       if k not in carried},
                        "chain": [_jsonable(term_parameters(t, result.baseline, rot))
                                  for t in result.baseline.terms if _chain(t)],
                        "form": [_jsonable(term_parameters(t, result.baseline, rot))
                                 for t in result.baseline.terms if _nuisance(t)],
                        "nrmse": ex.nrmse(pr, result.baseline),
                        "nrmse_heldout": ex.nrmse(pr, result.baseline, base_r)},
           "findings": [], "units": _units(rot)}
    for trial, before, _ in result.steps:
        params = term_parameters(trial.term, trial.model, rot)
        k = trial.round if 0 <= trial.round < len(result.trials) else len(result.trials) - 1
        others = sorted((t for t in result.trials[k] if t.term != trial.term
                         and physics_name(t.term) != physics_name(trial.term)), key=lambda t: -t.gain)
        runner_up = others[0] if others else None
        before_h = ex.heldout_residuals(pr, before)
        after_h = ex.heldout_residuals(pr, trial.model)
        out["findings"].append({
            "physics": physics_name(trial.term),
            "evidence": evidence(trial, pr.n_units, params, runner_up, rotational=rot),
            "where": where(pr, before, trial.model),
            "parameters": {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in params.items()},
            "nrmse_before": ex.nrmse(pr, before), "nrmse_after": ex.nrmse(pr, trial.model),
            "heldout_nrmse_before": ex.nrmse(pr, before, before_h),
            "heldout_nrmse_after": ex.nrmse(pr, trial.model, after_h),
            "heldout_gain": trial.gain, "p_value": trial.p, "t": trial.t})
    out["rejected"] = [{"physics": physics_name(t.term), "reason": why,
                        "heldout_gain": t.gain, "p_value": t.p,
                        "parameters": _jsonable(term_parameters(t.term, t.model, rot))}
                       for t, why in getattr(result, "rejected", [])]
    final = result.final
    fr = ex.heldout_residuals(pr, final)
    out["final"] = {"terms": [physics_name(t) for t in final.terms if not _carried(t)],
                    "parameters": {k: float(v) for k, v in final.coef.items() if k not in carried},
                    "nonlinear_parameters": {k: (list(v) if isinstance(v, tuple) else
                                                 (v if isinstance(v, dict) else float(v)))
                                             for k, v in final.nl.items()},
                    "nrmse": ex.nrmse(pr, final), "nrmse_heldout": ex.nrmse(pr, final, fr)}
    if response is not None:
        out["final"].update(response)
    out["rule"] = (f"a term is accepted when it lowers the held-out restoring-force error by at least "
                   f"{100 * ex.MIN_GAIN:.0f} % on average over {pr.n_units} held-out units (segments or "
                   f"blocks, {pr.n_folds}-fold cross-validation) and a one-sided sign-flip test over "
                   f"the units gives p <= {ex.MAX_P:g}, it beats every decoy (a generic shape naming no "
                   f"physics) by the same score, and its parameters are physical and resolved; every "
                   f"finding must survive removal from the final model by the same rule")
    return out


def _chain(term: str) -> bool:
    try:
        return lookup(term).chain
    except KeyError:
        return False


def _nuisance(term: str) -> bool:
    try:
        return lookup(term).nuisance
    except KeyError:
        return False


def _carried(term: str) -> bool:
    """The recording's chain and the baseline's form nuisances: fitted
    with every model, never part of one written out."""
    return _chain(term) or _nuisance(term)


def _jsonable(params):
    return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in params.items()}


#: A fitted AC-coupling corner below this is no coupling [Hz]: sensors'
#: corners are 0.001-5 Hz, and a recording whose coupling was undone
#: (rigctl) fits noise around zero, of either sign.
NO_CORNER_HZ = 1e-4


def _corner_text(c: dict) -> str:
    if c["corner_hz"] < NO_CORNER_HZ:
        return (f"{c['channel']} AC coupling none (fitted corner {c['corner_hz']:.2g} Hz, below "
                f"{NO_CORNER_HZ:g} Hz)")
    return f"{c['channel']} AC coupling corner {c['corner_hz']:.3g} Hz"


def summary(d: dict, source: str) -> str:
    lines = [f"identify explain: {source}",
             f"baseline {'+'.join(d['baseline']['terms'])}: NRMSE {100 * d['baseline']['nrmse']:.2f} % "
             f"(held-out {100 * d['baseline']['nrmse_heldout']:.2f} %)"]
    chain = d["baseline"].get("chain") or []
    if chain:
        lines.append("measurement chain (fitted with the baseline): " + "; ".join(
            _corner_text(c) for c in chain))
    for f in d["baseline"].get("form") or []:
        if f.get("term") == "stop_engagement":
            lines.append("stops (fitted with the baseline): share of each stiffness step rounded over "
                         + ", ".join(f"+-{k.split('_')[2][:-3]} % of the gap {v:.2f}" for k, v in f.items()
                                     if k.startswith("rounded_over_")))
    if not d["findings"]:
        lines.append("No missing physics: the recording holds nothing the baseline cannot explain "
                     "within its noise (no candidate passed the held-out rule).")
    for i, f in enumerate(d["findings"], 1):
        lines.append(f"{i}. {f['physics']}: {f['evidence']}")
        w = f["where"]
        lines.append(f"   where: {where_text(w)}")
        lines.append(f"   held-out NRMSE {100 * f['heldout_nrmse_before']:.2f} % -> "
                     f"{100 * f['heldout_nrmse_after']:.2f} %")
    for r in d.get("rejected", []):
        lines.append(f"not a finding: {r['physics']} - {r['reason']}")
    fin = d["final"]
    lines.append(f"final {'+'.join(fin['terms'])}: NRMSE {100 * fin['nrmse']:.2f} % "
                 f"(held-out {100 * fin['nrmse_heldout']:.2f} %)")
    if "response_nrmse_baseline" in fin:
        lines.append(f"response: simulated vs recorded NRMSE {100 * fin['response_nrmse_baseline']:.2f} % "
                     f"(baseline) -> {100 * fin['response_nrmse_final']:.2f} % (final)")
    for tr in d.get("trends", []):
        if tr.get("indicates"):
            lines.append(f"trend: {tr['evidence']} -> indicates {tr['indicates']}")
        elif "exponent" in tr:
            lines.append(f"trend: {tr['evidence']}")
        per = tr.get("per_frequency")
        if per:
            lines.append("   per frequency: " + "; ".join(
                f"{f:.3g} Hz: C1 {c:.4g}, J {j:.4g}" for f, c, j in
                zip(per["frequency_hz"], per["C1"], per["J"])))
    lines.append("rule: " + d["rule"])
    return "\n".join(lines)
