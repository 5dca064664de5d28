"""What ``identify explain`` says: findings with their evidence, location
and parameters, the final model, and the terminal summary."""

from __future__ import annotations

import numpy as np

from . import explain as ex

#: Catalogue name of each model term as reported.
PHYSICS = {
    "preload": "preload", "offset": "preload", "viscous_damping": "viscous_damping",
    "coulomb_friction": "coulomb_friction", "freeplay": "freeplay",
    "cubic_stiffness": "cubic_stiffness", "quadratic_damping": "quadratic_damping",
    "hysteresis": "hysteresis", "parameter_drift": "parameter_drift",
    "unmodelled_mode": "unmodelled_mode",
}


def physics_name(term: str) -> str:
    return "sensor_delay" if term.startswith("sensor_delay:") else PHYSICS.get(term, term)


def term_parameters(term: str, model: ex.Model, rotational: bool) -> dict:
    c = model.coef
    if term == "parameter_error":
        pe = model.nl.get("parameter_error", {})
        return {"off": pe.get("off", []), "summary": pe.get("summary", ""),
                "changes": pe.get("changes", {})}
    if term == "cubic_stiffness":
        return {"k3": c["k3"]}
    if term == "quadratic_damping":
        return {"c2": c["c2"]}
    if term == "hysteresis" and isinstance(model.nl["hysteresis"], dict):
        nl = model.nl["hysteresis"]
        kh = c["kh"]
        if nl["form"] == "bouc_wen":
            n = nl["n"]
            return {"form": "bouc_wen", "alpha": kh, "beta_gamma": nl["a"] * kh ** (1 - n),
                    "beta_delta": nl["d"] * kh ** (1 - n), "n": n,
                    "model": "Bouc-Wen: z' = alpha*q' - beta*(gamma*|q'|*|z|^(n-1)*z + delta*q'*|z|^n), "
                             "moment z (only beta*gamma and beta*delta are identifiable)"}
        return {"form": "iwan", "k_iwan": kh, "slip_max": nl["r_max"], "density_exponent": nl["chi"],
                "model": "Iwan/Masing: parallel Jenkins elements of equal stiffness, slip displacements "
                         "spread over (0, slip_max] with density ~ r^density_exponent; total stiffness k_iwan"}
    if term == "hysteresis":
        rate = model.nl["hysteresis"]
        return {"form": "dahl", "Fh": c["Fh"], "pre_sliding_stiffness": c["Fh"] * rate, "rate_per_unit": rate,
                "model": "Dahl: dz/dq = rate*(1 - z*sign(q')), moment Fh*z"}
    if term == "parameter_drift":
        return {"stiffness_change": c["stiffness_change"]}
    if term == "unmodelled_mode":
        return {"frequency_hz": model.nl["unmodelled_mode"], "modal_inertia": c["mode_inertia"],
                "damping_ratio": 0.02}
    if term.startswith("sensor_delay:"):
        return {"channel": term.split(":", 1)[1], "delay_s": c["delay_s"]}
    if term == "freeplay":
        s1, s2 = model.nl["freeplay"]
        return {"s1": s1, "s2": s2, "K1": c["K1"], "K2": c["K2"], "K3": c["K3"]}
    if term == "coulomb_friction":
        return {"Fc": c["Fc"]}
    if term == "viscous_damping":
        return {"C1": c["C1"]}
    if term in ("preload", "offset"):
        return {"P": c["P"]}
    return {}


def _units(rotational):
    if rotational:
        return dict(q="rad", qd="rad/s", f="N*m")
    return dict(q="m", qd="m/s", f="N")


def where(pr: ex.Prepared, before: ex.Model, after: ex.Model) -> dict:
    """Where the added term removes misfit: by state region, segment, time
    and excitation frequency."""
    r0 = ex.residual(pr, before)
    r1 = ex.residual(pr, after)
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
    return {"state": f"{qr}, {vr} ({u['q']}, {u['qd']})", "segments": segs,
            "time_s": [float(min(times)), float(max(times))], "frequency_hz": freqs}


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
    return text + "."


def param_units(rotational: bool) -> dict:
    """Units of every reported parameter, rotational or translational."""
    if rotational:
        q, f, J = "rad", "N·m", "kg·m²"
    else:
        q, f, J = "m", "N", "kg"
    return {"k3": f"{f}/{q}³", "c2": f"{f}·s²/{q}²", "Fh": f, "pre_sliding_stiffness": f"{f}/{q}",
            "rate_per_unit": f"1/{q}", "frequency_hz": "Hz", "alpha": f"{f}/{q}", "k_iwan": f"{f}/{q}",
            "slip_max": q, "density_exponent": "", "n": "", "modal_inertia": J, "mode_inertia": J,
            "s1": q, "s2": q, "K1": f"{f}/{q}", "K2": f"{f}/{q}", "K3": f"{f}/{q}", "K": f"{f}/{q}",
            "Fc": f, "C1": f"{f}·s/{q}", "P": f, "J": J}


def fmt_param(name, v, units) -> str:
    if isinstance(v, str):
        return f"{name} = {v}"
    if not isinstance(v, (int, float, np.floating)):
        return f"{name} = {v}"
    if name == "stiffness_change":
        return f"stiffness change {100 * v:+.2f} % from start to end"
    if name == "delay_s":
        return f"delay {1e3 * v:.3f} ms"
    if name == "damping_ratio":
        return f"damping ratio {v:g} (assumed)"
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
    out = {"baseline": {"terms": [physics_name(t) if t not in ("inertia", "offset", "linear_stiffness")
                                  else t for t in result.baseline.terms],
                        "parameters": {k: float(v) for k, v in result.baseline.coef.items()},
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
    out["final"] = {"terms": [physics_name(t) for t in final.terms],
                    "parameters": {k: float(v) for k, v in final.coef.items()},
                    "nonlinear_parameters": {k: (list(v) if isinstance(v, tuple) else
                                                 (v if isinstance(v, dict) else float(v)))
                                             for k, v in final.nl.items()},
                    "nrmse": ex.nrmse(pr, final), "nrmse_heldout": ex.nrmse(pr, final, fr)}
    if response is not None:
        out["final"].update(response)
    out["rule"] = (f"a term is accepted when it lowers the held-out restoring-force error by at least "
                   f"{100 * ex.MIN_GAIN:.0f} % on average over {pr.n_units} held-out units (segments or "
                   f"blocks, {pr.n_folds}-fold cross-validation) and a one-sided sign-flip test over "
                   f"the units gives p <= {ex.MAX_P:g}")
    return out


def _jsonable(params):
    return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in params.items()}


def summary(d: dict, source: str) -> str:
    lines = [f"identify explain: {source}",
             f"baseline {'+'.join(d['baseline']['terms'])}: NRMSE {100 * d['baseline']['nrmse']:.2f} % "
             f"(held-out {100 * d['baseline']['nrmse_heldout']:.2f} %)"]
    if not d["findings"]:
        lines.append("No missing physics: the recording holds nothing the baseline cannot explain "
                     "within its noise (no candidate passed the held-out rule).")
    for i, f in enumerate(d["findings"], 1):
        lines.append(f"{i}. {f['physics']}: {f['evidence']}")
        w = f["where"]
        lines.append(f"   where: {w['state']}; segments {w['segments'][:12]}"
                     f"{'...' if len(w['segments']) > 12 else ''}; "
                     f"t = {w['time_s'][0]:.1f}..{w['time_s'][1]:.1f} s; f = {w['frequency_hz']}")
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
