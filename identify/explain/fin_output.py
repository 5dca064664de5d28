"""What ``identify explain --baseline FIN_MODEL`` says: the JSON, the
terminal summary, where each finding lies (time, frequency, hinge state,
channel) and the report figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from . import fin_baseline as fb
from . import fin_parameters as fp
from .fin_parameters import fin_term
from .search import MAX_P, MIN_GAIN

N_WINDOWS = 64


def physics_name(term: str) -> str:
    return "sensor_delay" if term.startswith("sensor_delay:") else term


def _params(state: fb.FinModelState, name: str, fc=None) -> dict:
    if name == fp.NAME and fc is not None:
        # which parameters are off, with their jackknife errors in this model
        return fp.changes(fc, state)
    nl = dict(state.terms).get(name)
    coef = {k: v for (n, k), v in state.coef.items() if n == name}
    return {k: (float(v) if isinstance(v, (float, np.floating)) else v)
            for k, v in fin_term(name).fin_parameters(coef, nl, name).items()}


def _units(name):
    return {**fin_term(name).fin_units, "frequency_hz": "Hz", "modal_mass_kg": "kg"}


def params_text(name, params) -> str:
    if name == fp.NAME and "summary" in params:
        return params["summary"]
    u = _units(name)
    out = []
    for k, v in params.items():
        if not isinstance(v, (int, float)):
            continue
        out.append(f"{k} = {v:.4g}{(' ' + u[k]) if k in u else ''}")
    return ", ".join(out)


def heldout_nrmse(fc, terms) -> dict:
    """Held-out misfit per channel, as a share of the recorded response's
    rms in the analysis band."""
    r = fb.heldout(fc, terms).reshape(-1, 2) / fc.scale
    y = fc.y_rec[fc.keep]
    return {c: float(np.sqrt(np.mean(r[:, j] ** 2)) / max(np.std(y[:, j]), 1e-300))
            for j, c in enumerate(fb.CHANNELS)}


def where(fc, before: list, after: list) -> dict:
    """Where adding a term removes misfit: time spans holding half of the
    improvement, the band of the residual spectrum it comes from, the hinge
    state (free-play region of φ, |φ̇|) and the channel."""
    from scipy.signal import welch
    r0 = fb.residual(fc, fb.fit(fc, before)).reshape(-1, 2)
    r1 = fb.residual(fc, fb.fit(fc, after)).reshape(-1, 2)
    g2 = r0 ** 2 - r1 ** 2
    g = g2.sum(axis=1)
    t = fc.time_s[fc.keep]
    out: dict[str, Any] = {}
    # time
    edges = np.linspace(t[0], t[-1], N_WINDOWS + 1)
    b = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, N_WINDOWS - 1)
    gw = np.bincount(b, g, minlength=N_WINDOWS)
    total = float(np.sum(np.maximum(gw, 0)))
    chosen = np.zeros(N_WINDOWS, bool)
    acc = 0.0
    for j in np.argsort(gw)[::-1]:
        if gw[j] <= 0 or acc >= 0.5 * total:
            break
        chosen[j] = True
        acc += gw[j]
    spans, j = [], 0
    while j < N_WINDOWS:
        if chosen[j]:
            k = j
            while k + 1 < N_WINDOWS and chosen[k + 1]:
                k += 1
            spans.append([float(edges[j]), float(edges[k + 1])])
            j = k + 1
        else:
            j += 1
    out["time_spans_s"] = spans
    out["time_share"] = acc / total if total > 0 else 0.0
    out["time_s"] = [float(t[0]), float(t[-1])]
    # frequency: where the residual's power falls, both channels (scaled)
    nps = min(1024, len(t) // 8)
    d = None
    for jc in range(2):
        f, P0 = welch(r0[:, jc], fs=fc.fs, nperseg=nps)
        _, P1 = welch(r1[:, jc], fs=fc.fs, nperseg=nps)
        d = np.maximum(P0 - P1, 0.0) if d is None else d + np.maximum(P0 - P1, 0.0)
    if d is not None and d.sum() > 0:
        c = np.cumsum(d) / d.sum()
        out["frequency_range_hz"] = [float(f[np.searchsorted(c, 0.25)]),
                                     float(f[min(np.searchsorted(c, 0.75), len(f) - 1)])]
        out["frequency_peak_hz"] = float(f[int(np.argmax(d))])
        out["frequency_basis"] = "band of the residual spectrum the improvement comes from"
    # hinge state at the samples (baseline simulation)
    phi = fc.phi[::fc.steps][fc.keep]
    dphi = fc.dphi[::fc.steps][fc.keep]
    h = fc.hinge
    reg = np.where(phi < h.s1, 0, np.where(phi > h.s2, 2, 1))
    gp = np.maximum(g, 0.0)
    gs = max(gp.sum(), 1e-300)
    share = {name: float(gp[reg == k].sum() / gs) for k, name in
             enumerate(("below s1", "in the gap", "above s2"))}
    occ = {name: float(np.mean(reg == k)) for k, name in enumerate(("below s1", "in the gap", "above s2"))}
    q = np.quantile(np.abs(dphi), [1 / 3, 2 / 3])
    rk = np.searchsorted(q, np.abs(dphi))
    rate = ("slow", "moderate rate", "fast")[int(np.argmax(np.bincount(rk, gp, minlength=3)))]
    top = max(share, key=lambda k: share[k] / max(occ[k], 1e-300))
    out["state"] = (f"φ {top} ({100 * share[top]:.0f} % of the improvement, {100 * occ[top]:.0f} % of the "
                    f"samples), {rate} |φ̇|")
    out["state_share"] = share
    ch = np.maximum(g2, 0).sum(axis=0)
    out["channel_share"] = {c: float(ch[j] / max(ch.sum(), 1e-300)) for j, c in enumerate(fb.CHANNELS)}
    return out


def where_text(w) -> str:
    parts = [w["state"]]
    if w.get("time_spans_s"):
        sp = w["time_spans_s"]
        parts.append("t = " + ", ".join(f"{a:.2f}..{b:.2f} s" for a, b in sp[:5]) + (" ..." if len(sp) > 5 else "")
                     + f" ({100 * w['time_share']:.0f} % of the improvement)")
    if w.get("frequency_range_hz"):
        lo, hi = w["frequency_range_hz"]
        parts.append(f"f = {lo:.4g}..{hi:.4g} Hz (peak {w['frequency_peak_hz']:.4g} Hz)")
    cs = w.get("channel_share", {})
    if cs:
        parts.append(", ".join(f"{100 * v:.0f} % in {c}" for c, v in cs.items()))
    return "; ".join(parts)


def response_nrmse(fc, state: fb.FinModelState) -> dict | None:
    """The final model simulated exactly (no linearisation) against the
    recording, per channel, when every term can be carried by the
    simulation; None otherwise."""
    sim = fc.baseline_sim()
    for name, nl in state.terms:
        coef = {k: v for (n, k), v in state.coef.items() if n == name}
        if not fin_term(name).fin_simulate(coef, nl, sim, name):
            return None
    y = fc.simulate(sim)
    rec = fc.y_rec[fc.keep]
    return {c: float(np.sqrt(np.mean((rec[:, j] - y[fc.keep][:, j]) ** 2)) / max(np.std(rec[:, j]), 1e-300))
            for j, c in enumerate(fb.CHANNELS)}


def _nrmse_of(fc, y):
    rec = fc.y_rec[fc.keep]
    return {c: float(np.sqrt(np.mean((rec[:, j] - y[fc.keep][:, j]) ** 2)) / max(np.std(rec[:, j]), 1e-300))
            for j, c in enumerate(fb.CHANNELS)}


def build(res: fb.FinResult) -> dict:
    fc = res.fc
    spec = fc.spec
    out: dict[str, Any] = {
        "baseline": {"model": "coupled fin", "file": spec.source, **spec.as_dict(),
                     "reduced_dof": int(fc.model.n),
                     "nrmse": _nrmse_of(fc, fc.y_sim), "nrmse_heldout": heldout_nrmse(fc, [])},
        "findings": [], "units": {"displacement": "m", "acceleration": "m/s^2"}}
    final_terms = res.final.terms
    # findings and the final model are scored where the final model was fitted
    # (the fin linearised about a refined model: explain.fin_refine)
    fc = res.lin if res.lin is not None else res.fc
    for tr in res.steps:
        name = tr.term
        item = next(x for x in final_terms if x[0] == name)
        before = [x for x in final_terms if x is not item]
        params = _params(res.final, name, fc)
        k = tr.round if 0 <= tr.round < len(res.trials) else len(res.trials) - 1
        others = sorted((t for t in res.trials[k] if physics_name(t.term) != physics_name(name)),
                        key=lambda t: -t.gain)
        text = (f"Adding {physics_name(name)} lowers the held-out response error by {100 * tr.gain:.1f} % on "
                f"average over {fc.n_units} held-out blocks (sign-flip p = {tr.p:.1g}); "
                + params_text(name, params))
        if others:
            text += (f"; the closest alternative, {others[0].term.replace(':', ' on ')}, explains "
                     f"{100 * others[0].gain:.1f} %")
        extra = fin_term(name).fin_evidence(params)
        text += "." + (f" It reads as {extra}." if extra else "")
        out["findings"].append({
            "physics": physics_name(name), "term": name, "evidence": text,
            "where": where(fc, before, final_terms), "parameters": params,
            "heldout_nrmse_before": heldout_nrmse(fc, before), "heldout_nrmse_after": heldout_nrmse(fc, final_terms),
            "heldout_gain": tr.gain, "p_value": tr.p, "t": tr.t,
            "refinement_iterations": _refined_iterations(res, k, name)})
    out["rejected"] = [{"physics": physics_name(t.term), "term": t.term, "reason": why, "heldout_gain": t.gain,
                        "p_value": t.p} for t, why in res.rejected]
    final = {"terms": [physics_name(n) for n, _ in final_terms],
             "parameters": {n: _params(res.final, n, fc) for n, _ in final_terms},
             "nrmse_heldout": heldout_nrmse(fc, final_terms),
             "nrmse_first_order": _first_order_nrmse(fc, res.final)}
    resp = response_nrmse(fc, res.final) if final_terms else final["nrmse_first_order"]
    final["response_nrmse"] = resp
    final["response_simulated"] = resp is not None
    out["final"] = final
    out["rule"] = (f"a term is accepted when it lowers the held-out response error (tip displacement and "
                   f"acceleration, each scaled by the baseline's misfit) by at least {100 * MIN_GAIN:.0f} % on "
                   f"average over {fc.n_units} blocks ({fc.n_folds}-fold cross-validation) and a one-sided "
                   f"sign-flip test over the blocks gives p <= {MAX_P:g}, and its parameters are physical; "
                   f"every finding must survive removal from the final model by the same rule")
    return out


def _refined_iterations(res, k, name) -> int:
    """Re-simulations the Gauss–Newton refinement took for the finding's
    forward trial (explain.fin_refine; 0: its first-order fit held)."""
    for t in res.trials[k] if 0 <= k < len(res.trials) else []:
        if t.term == name:
            return int(getattr(t, "refined", {}).get("iterations", 0))
    return 0


def _first_order_nrmse(fc, state):
    """Misfit of baseline + the terms' first-order responses (in-sample)."""
    r = fb.residual(fc, state).reshape(-1, 2) / fc.scale
    y = fc.y_rec[fc.keep]
    return {c: float(np.sqrt(np.mean(r[:, j] ** 2)) / max(np.std(y[:, j]), 1e-300))
            for j, c in enumerate(fb.CHANNELS)}


def _pct(d):
    return ", ".join(f"{c} {100 * v:.2f} %" for c, v in d.items())


def summary(d: dict, source) -> str:
    b = d["baseline"]
    lines = [f"identify explain: {source}",
             f"baseline coupled fin ({b['file']}: {b['modes_a']}+{b['modes_b']} modes, {b['reduced_dof']} DOF): "
             f"NRMSE {_pct(b['nrmse'])} (held-out {_pct(b['nrmse_heldout'])})"]
    if not d["findings"]:
        lines.append("No missing physics: the recording holds nothing the fin model cannot explain within "
                     "its noise (no candidate passed the held-out rule).")
    for i, f in enumerate(d["findings"], 1):
        lines.append(f"{i}. {f['physics']}: {f['evidence']}")
        lines.append(f"   where: {where_text(f['where'])}")
        lines.append(f"   held-out NRMSE {_pct(f['heldout_nrmse_before'])} -> {_pct(f['heldout_nrmse_after'])}")
    for r in d.get("rejected", []):
        lines.append(f"not a finding: {r['physics']} - {r['reason']}")
    fin = d["final"]
    lines.append(f"final {'+'.join(['fin'] + fin['terms'])}: held-out NRMSE {_pct(fin['nrmse_heldout'])}")
    if fin.get("response_simulated") and fin["terms"]:
        lines.append(f"response: final model simulated against the recording, NRMSE {_pct(fin['response_nrmse'])} "
                     f"(baseline {_pct(b['nrmse'])})")
    elif fin["terms"]:
        lines.append("response: the simulation cannot carry every final term; first-order NRMSE "
                     f"{_pct(fin['nrmse_first_order'])}")
    lines.append("rule: " + d["rule"])
    return "\n".join(lines)


def write_report(res: fb.FinResult, d: dict, out_dir) -> list[Path]:
    """Residual spectra (baseline and final) beside the recorded response,
    and the residual in time, per channel."""
    from scipy.signal import welch

    from ..figures import save_figure
    from .report import _plt
    plt = _plt()
    fc = res.fc
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    r0 = fb.residual(fc, fb.FinModelState([])).reshape(-1, 2) / fc.scale
    r1 = fb.residual(fc, res.final).reshape(-1, 2) / fc.scale
    y = fc.y_rec[fc.keep]
    t = fc.time_s[fc.keep]
    nps = min(2048, len(t) // 8)
    fig, ax = plt.subplots(2, 2, figsize=(12, 7))
    units = ("m", "m/s²")
    for j, c in enumerate(fb.CHANNELS):
        for x, lab, kw in ((y[:, j], "recorded", dict(color="0.6")), (r0[:, j], "baseline misfit", dict(color="C3")),
                           (r1[:, j], "final misfit", dict(color="C0"))):
            f, P = welch(x, fs=fc.fs, nperseg=nps)
            ax[0, j].semilogy(f, np.sqrt(P), label=lab, **kw)
        ax[0, j].set_xlabel("frequency [Hz]")
        ax[0, j].set_ylabel(f"{c} ASD [{units[j]}/√Hz]")
        ax[0, j].legend(fontsize=8)
        ax[1, j].plot(t, r0[:, j], color="C3", lw=0.5, label="baseline misfit")
        ax[1, j].plot(t, r1[:, j], color="C0", lw=0.5, label="final misfit")
        ax[1, j].set_xlabel("time [s]")
        ax[1, j].set_ylabel(f"{c} misfit [{units[j]}]")
        ax[1, j].legend(fontsize=8)
    names = ", ".join(f["physics"] for f in d["findings"]) or "no finding"
    fig.suptitle(f"explain against the coupled fin: {names}")
    fig.tight_layout()
    p = out_dir / "fin_residuals.png"
    save_figure(fig, p)
    plt.close(fig)
    sp = out_dir / "summary.txt"
    from ..atomic import write_text_atomic
    write_text_atomic(sp, summary(d, fc.rec.source) + "\n")
    return [p, sp]
