"""``identify update MODEL.toml MEASURED... [--groups GROUPS.toml] [--json OUT]
[--plots DIR] [--model-out PREFIX]``: the response function method."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..atomic import write_text_atomic
from ..structure.errors import ModelError
from ..structure.mac import mac

if TYPE_CHECKING:
    from .model_file import UpdateModel
    from .rfm import MeasuredSet, UpdateResult

HELP = "improve a substructure model from measured FRFs (response function method, Lin & Ewins)"


def add_arguments(p):
    p.add_argument("model", help="model file (.toml): [model], [[group]], [update]")
    p.add_argument("measured", nargs="+", help="measured FRFs: UFF 58 (.uff/.unv), CSV table (.csv) or run file (.h5)")
    p.add_argument("--groups", metavar="GROUPS.toml", help="[[group]] tables in a separate file")
    p.add_argument("--run", help="run name inside a run file with several runs")
    p.add_argument("--json", metavar="OUT", help="write factors, frequencies, MAC and iteration history as JSON")
    p.add_argument("--plots", metavar="DIR", help="write mobility curves and mode shapes, analytical/measured/improved")
    p.add_argument("--model-out", metavar="PREFIX",
                   help="write the improved model: PREFIX_K.mtx, _M.mtx, _dofs.txt, _nodes.txt and PREFIX.toml "
                        "(a [substructure] table for identify synth)")


@dataclass
class Outcome:
    model: UpdateModel
    meas: MeasuredSet
    result: UpdateResult
    json: dict
    modes0: tuple
    modes1: tuple
    measured_modes: tuple
    ema: Any = None


def measured_modes(meas, peaks_hz, use_ema=True, band=None):
    """Measured natural frequencies and shapes on the rows of the reference
    with most rows: by sdypy-EMA (LSCF + LSFD) near the peaks of Σ|H|, or,
    with ``ema = false``, the peaks themselves and quadrature picking (Im H
    at the peak). Returns (f, shapes, column, damping or None, EMAResult or None)."""
    col = max(meas.columns, key=lambda c: len(c.rows))
    f, H = meas.freq_hz, col.H
    if band is not None:
        # only the update's band: a measured axis reaching down to a free–free
        # test piece's suspension modes spoils the LSFD shapes (MAC < 0.3)
        keep = (f >= band[0]) & (f <= band[1])
        f, H = f[keep], H[:, keep]
        peaks_hz = np.asarray(peaks_hz)[(np.asarray(peaks_hz) >= band[0])
                                        & (np.asarray(peaks_hz) <= band[1])]
    if use_ema and len(peaks_hz):
        from .ema import identify_modes
        r = identify_modes(f, H, peaks_hz)
        return r.freq_hz, r.shapes, col, r.damping, r
    idx = [int(np.argmin(np.abs(f - p))) for p in peaks_hz]
    shapes = np.column_stack([H[:, k].imag for k in idx]) if idx else np.zeros((len(col.rows), 0))
    return np.asarray(peaks_hz), shapes, col, None, None


def _pair(mac_m, fa=None, f_lo=0.0):
    """Analytical mode index paired with each measured mode (largest MAC).
    Rigid-body modes (``fa`` below 1 % of the band's low edge ``f_lo``) are
    left out: a free–free test piece on a suspension shows them far below any
    measured mode, and on the measured rows they can out-MAC the elastic one."""
    m = np.array(mac_m, dtype=float, copy=True)
    if fa is not None and m.shape[0] == len(fa):
        rigid = np.asarray(fa) < 0.01 * f_lo
        if not rigid.all():
            m[rigid, :] = -1.0
    return [int(np.argmax(m[:, j])) for j in range(m.shape[1])]


def run_update(model_path, measured_paths, groups=None, run=None, verbose=print) -> Outcome:
    from .frf_io import read_measured, to_measured_set
    from .model_file import read_model
    from .rfm import ModalFRF, eigen, measured_peaks, natural_frequencies, pick_points, update
    model = read_model(model_path, groups)
    frfs = []
    for p in measured_paths:
        frfs += read_measured(p, run)
    meas = to_measured_set(frfs, model.sub)
    o = model.options
    f = meas.freq_hz
    if np.any(f < 0) or not np.all(np.isfinite(f)):
        raise ModelError(meas.sources[0], "frequency axis holds negative or non-finite values")
    f_lo = o["f_min_hz"] if o["f_min_hz"] is not None else f[f > 0].min() if np.any(f > 0) else 0.0
    f_hi = o["f_max_hz"] if o["f_max_hz"] is not None else f.max()
    if f_lo > f.max() or f_hi < f[f > 0].min() or f_lo >= f_hi:
        raise ModelError(model.source, f"[update] band {f_lo:g}–{f_hi:g} Hz lies outside the measured "
                                       f"frequency axis {f.min():g}–{f.max():g} Hz")
    engine = ModalFRF(o["modes"], 2.5 * f_hi, o["residual"])
    K0, M0 = model.matrices(np.ones(len(model.parameters)))
    lam0, phi0, complete = eigen(K0, M0, o["modes"], 2.5 * f_hi, shift=(2 * np.pi * f_hi) ** 2 * 0.01)
    f_top = natural_frequencies(lam0)[-1]
    if complete and f_hi > f_top:
        raise ModelError(meas.sources[0], f"frequency axis reaches {f_hi:g} Hz, beyond the model's range: its "
                                          f"highest natural frequency is {f_top:.4g} Hz (a finer mesh or "
                                          f"[update] f_max_hz)")
    if not complete and f_hi > f_top / 1.5:
        raise ModelError(meas.sources[0], f"frequency axis reaches {f_hi:g} Hz, beyond the model's range: "
                                          f"[update] modes = {o['modes']} reach {f_top:.4g} Hz; the band must "
                                          f"stay below 1/1.5 of it (more modes or f_max_hz)")
    peaks = measured_peaks(f, meas)
    fa0 = natural_frequencies(lam0)
    idx = pick_points(f, fa0[(fa0 > 0)], peaks, model.loss_factor, o["points"], o["exclude_widths"], f_lo, f_hi)
    idx = idx[np.all([np.all(np.isfinite(c.H[:, idx]), axis=0) for c in meas.columns], axis=0)]
    n_par = len(model.parameters)
    if 2 * idx.size * meas.n_rows < n_par:
        raise ModelError(model.source, f"only {idx.size} usable frequency points away from the resonances "
                                       f"for {n_par} parameters; widen the band or lower exclude_widths")
    if verbose:
        verbose(f"model {model.sub.name}: {model.sub.n} DOF, {n_par} parameters "
                f"({', '.join(p.name for p in model.parameters)}); {meas.n_rows} measured FRFs at "
                f"{len(meas.columns)} reference point(s); {idx.size} frequency points "
                f"{f[idx].min():.4g}–{f[idx].max():.4g} Hz away from {len(peaks)} measured and "
                f"{np.sum((fa0 > 0) & (fa0 <= f_hi))} analytical resonances")

    def say(h):
        if verbose:
            verbose(f"  iteration {h['iteration']:2d}: max change {h['max_change']:.3e}  factors "
                    + " ".join(f"{v:.5f}" for v in h["factors"]))
    res = update(model, meas, engine, idx, verbose=say)
    K1, M1 = model.matrices(res.factors)
    lam1, phi1, _ = eigen(K1, M1, o["modes"], 2.5 * f_hi, shift=(2 * np.pi * f_hi) ** 2 * 0.01)
    fm, shapes, col, damping, ema = measured_modes(meas, peaks, o["ema"], (f_lo, f_hi))
    mac0 = mac(phi0[col.rows], shapes) if shapes.size else np.zeros((phi0.shape[1], 0))
    mac1 = mac(phi1[col.rows], shapes) if shapes.size else np.zeros((phi1.shape[1], 0))
    fa1 = natural_frequencies(lam1)
    p0, p1 = _pair(mac0, fa0, f_lo), _pair(mac1, fa1, f_lo)
    js = {
        "model": model.sub.name, "dof": model.sub.n, "loss_factor": model.loss_factor,
        "measured_files": meas.sources, "measured_frfs": meas.n_rows,
        "reference_points": [model.sub.label(c.ref) for c in meas.columns],
        "parameters": [{"name": p.name, "factor": float(x), "uncertainty": float(u)}
                       for p, x, u in zip(model.parameters, res.factors, res.uncertainty)],
        "iterations": res.iterations, "converged": bool(res.converged),
        "tolerance": o["tolerance"], "regularisation": o["regularisation"], "rule": o["rule"],
        "stacked_rank": res.rank, "equations": res.n_equations,
        "points_hz": [float(v) for v in res.points_hz],
        "measured_peaks_hz": [float(v) for v in fm],
        "measured_modes_by": "sdypy-EMA LSCF/LSFD" if ema is not None else "peak picking, quadrature shapes",
        "modes": [{"measured_hz": float(fm[j]),
                   "measured_damping": None if damping is None else float(damping[j]), "before_hz": float(fa0[p0[j]]), "after_hz": float(fa1[p1[j]]),
                   "mac_before": float(mac0[p0[j], j]), "mac_after": float(mac1[p1[j], j])}
                  for j in range(len(fm))],
        "mac_after": mac1[sorted(set(p1))].tolist() if len(fm) else [],
        "mac_after_rows_modes": [int(v) + 1 for v in sorted(set(p1))],
        "history": res.history,
        "modal_engine": {"modes": int(lam0.size), "complete": bool(complete), "residual": bool(engine.n_res > 0)},
    }
    return Outcome(model, meas, res, js, (lam0, phi0), (lam1, phi1), (fm, shapes, col, idx), ema)


def _print(js):
    print("parameter        factor     ± 1σ")
    for p in js["parameters"]:
        print(f"{p['name']:14s} {p['factor']:9.5f}  {p['uncertainty']:.2e}")
    print(f"{js['iterations']} iterations, {'converged' if js['converged'] else 'NOT converged'} "
          f"(tolerance {js['tolerance']:g}); stacked system {js['equations']} equations, rank {js['stacked_rank']}")
    if js["modes"]:
        print("mode  measured Hz   before Hz  (err %)  MAC    after Hz  (err %)  MAC")
        for k, m in enumerate(js["modes"], start=1):
            e0 = 100 * (m["before_hz"] / m["measured_hz"] - 1)
            e1 = 100 * (m["after_hz"] / m["measured_hz"] - 1)
            print(f"{k:4d} {m['measured_hz']:11.3f} {m['before_hz']:11.3f} {e0:8.3f} {m['mac_before']:6.3f} "
                  f"{m['after_hz']:10.3f} {e1:8.3f} {m['mac_after']:6.3f}")


def write_model(out: Outcome, prefix) -> list[Path]:
    from ..structure.importers import write_mtx
    from ..structure.model import Substructure
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    m = out.model
    K, M = m.matrices(out.result.factors)
    s = m.sub
    if s.dof_map is None:
        raise ModelError(m.source, "--model-out needs a model with a DOF map")
    coords = s.coords if s.coords is not None else np.zeros((0, 3))
    ids = s.node_ids if s.node_ids is not None else np.zeros(0, int)
    files = write_mtx(Substructure(s.name, K, M, s.dof_map, ids, coords), prefix)
    toml = (f"# improved by identify update from {', '.join(out.meas.sources)}\n"
            + "".join(f"# {p['name']} = {p['factor']:.6g} ± {p['uncertainty']:.2g}\n" for p in out.json["parameters"])
            + f"[substructure.{s.name}]\n"
            + f'stiffness = "{files[0].name}"\nmass = "{files[1].name}"\n'
            + f'dof_map = "{files[2].name}"\nnodes = "{files[3].name}"\n'
            + "# add interface = [...] and modes or cutoff_hz for the synthesis\n")
    t = prefix.with_name(prefix.name + ".toml")
    write_text_atomic(t, toml)
    return files + [t]


def run(args) -> int:
    out = run_update(args.model, args.measured, args.groups, args.run)
    _print(out.json)
    if args.json:
        write_text_atomic(args.json, json.dumps(out.json, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.model_out:
        for p in write_model(out, args.model_out):
            print(f"wrote {p}")
    if args.plots:
        from .plots import update_figures
        for p in update_figures(out, Path(args.plots)):
            print(f"wrote {p}")
    return 0

