"""``identify verify``: the verification report of the coupled fin.

    identify verify --out DIR [--hinge MODEL.json] [--json OUT] [--modes-a 1] [--modes-b 6]
                    [--only linear,random,sweep,sine40] [--levels 1,10,30,100,300,1000] [--quick]
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_text_atomic
from ..errors import RecordingError
from ..hinge import HingeParams, paper_hinge

HELP = "verify the coupled fin with its nonlinear hinge: Tables 3–4, MAC, Figs. 17, 2, 18"
RUNS = ("linear", "random", "sweep", "sine40")


def add_arguments(p):
    p.add_argument("--out", required=True, metavar="DIR", help="folder for report.json, summary.txt and figures")
    p.add_argument("--hinge", metavar="MODEL.json",
                   help="hinge model from `identify fit --model-out` (default: Table 1's average row)")
    p.add_argument("--json", metavar="OUT", help="also write the report JSON here")
    p.add_argument("--model-out", metavar="FIN.toml",
                   help="write the verified fin (modes, hinge) as a FIN_MODEL for `identify explain --baseline`")
    p.add_argument("--modes-a", type=int, default=1, help="fixed-interface modes of A (paper: 1)")
    p.add_argument("--modes-b", type=int, default=6, help="fixed-interface modes of B (paper: 6)")
    p.add_argument("--only", default=",".join(RUNS), help=f"comma-separated subset of {', '.join(RUNS)}")
    p.add_argument("--levels", default="1,10,30,100,300,1000", help="random-excitation tip-force levels, N rms")
    p.add_argument("--sweep-c1", type=float, default=0.01,
                   help="hinge viscous damping for the light-damping sweeps, N·m·s/rad (the identified one is also run)")
    p.add_argument("--quick", action="store_true", help="shorter records and coarser sweeps (for tests)")


def read_hinge(path) -> HingeParams:
    from ..modelfile import read_model_file
    d = read_model_file(path, "hinge model file")
    p = d["parameters"]
    need = ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P")
    missing = [k for k in need if k not in p]
    if missing:
        raise RecordingError(path, f"hinge model lacks parameter(s) {', '.join(missing)} (expected hinge_eq3)")
    for k in ("K1", "K2", "K3"):
        if not p[k] > 0:
            raise RecordingError(path, f"hinge stiffness {k} is {p[k]!r}, expected > 0")
    if p["C1"] < 0:
        raise RecordingError(path, f"hinge damping C1 is {p['C1']!r}, expected >= 0")
    return HingeParams.from_fit({**p, "J": 0.0})


def _parse(args):
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = [s for s in only if s not in RUNS]
    if bad or not only:
        raise RecordingError("--only", f"unknown run(s) {', '.join(bad) or '(none)'}; expected some of {', '.join(RUNS)}")
    try:
        levels = [float(v) for v in args.levels.split(",")]
    except ValueError:
        raise RecordingError("--levels", f"{args.levels!r} is not a comma-separated list of numbers") from None
    if not levels or any(not (np.isfinite(v) and v > 0) for v in levels):
        raise RecordingError("--levels", f"levels must be positive numbers, got {args.levels!r}")
    for name in ("modes_a", "modes_b"):
        if getattr(args, name) < 1:
            raise RecordingError(f"--{name.replace('_', '-')}", f"needs at least 1 mode, got {getattr(args, name)}")
    if not args.sweep_c1 >= 0:
        raise RecordingError("--sweep-c1", f"must be >= 0, got {args.sweep_c1!r}")
    return only, sorted(levels)


def _strip(d):
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items() if not k.startswith("_")}
    if isinstance(d, list):
        return [_strip(v) for v in d]
    if isinstance(d, np.generic):
        return d.item()
    return d


def run(args) -> int:
    from . import verify as V
    from . import verify_plots as P
    from .model import build_model
    only, levels = _parse(args)
    hinge = read_hinge(args.hinge) if args.hinge else paper_hinge().replace(J=0.0)
    from ..atomic import check_outputs
    check_outputs(getattr(args, "model_out", None))
    out = Path(args.out)
    tmp = out.with_name(out.name + ".part")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        fixed = build_model(args.modes_a, args.modes_b, fixed=True)
        rep: dict[str, Any] = {"hinge": hinge.as_dict(), "modes": {"A": args.modes_a, "B": args.modes_b},
               "reduced_size": fixed.n, "geometry": fixed.geometry.__dict__.copy(), "figures": []}
        lines = []
        lin = None
        if "linear" in only or "random" in only:
            free = build_model(args.modes_a, args.modes_b, fixed=False)
            conv = V.converged_free(args.modes_a, args.modes_b, hinge)
            lin = V.linear_cases(fixed, free, hinge, free_converged=conv)
            if "linear" in only:
                rep["linear"] = lin
                P.mac_grid(lin, tmp / "mac.png")
                rep["figures"].append("mac.png")
                lines += _tables(lin)
        q = args.quick
        if "random" in only:
            dur = 3.0 if q else 8.0
            rep["random"] = V.random_levels(fixed, hinge, levels, duration=dur)
            rep["random_no_friction"] = V.random_levels(fixed, hinge.replace(Fc=0.0), levels, duration=dur)
            assert lin is not None  # computed above for "random"
            P.level_dependence(rep["random"], lin, tmp / "level_dependence.png", rep["random_no_friction"])
            rep["figures"].append("level_dependence.png")
            lines += ["", "Random 10–400 Hz at the tip, first frequency (one-mode fit of H1) against level:",
                      "  level N rms | identified hinge Hz | Fc = 0 Hz"]
            for a, b in zip(rep["random"]["levels"], rep["random_no_friction"]["levels"]):
                fa = "stuck (> band)" if a["outside_band"] else f"{a['first_frequency_hz']:8.1f} ± {a['uncertainty_hz']:.1f}"
                lines.append(f"  {a['level_N_rms']:11.3g} | {fa:>19s} | {b['first_frequency_hz']:7.1f} ± {b['uncertainty_hz']:.1f}")
        if "sweep" in only:
            fr = np.geomspace(40.0, 200.0, 24 if q else 40)
            hold = 20 if q else 40
            runs = []
            for c1, amp in ((args.sweep_c1, 0.05), (args.sweep_c1, 3.0), (hinge.C1, 3.0)):
                r = V.stepped_sweep(fixed, hinge.replace(C1=c1, Fc=0.0), amp, fr, hold_cycles=hold,
                                    measure_cycles=8)
                r["C1"] = c1
                runs.append(r)
            rep["sweep"] = {"note": "Fc = 0 in the sweeps; C1 as given per run", "runs": runs}
            P.sweeps(runs, tmp / "sweeps.png")
            rep["figures"].append("sweeps.png")
            lines += ["", "Stepped sine up/down (tip force, A clamped):"]
            for r in runs:
                lines.append(f"  {r['amplitude_N']:5g} N, C1 {r['C1']:g}: peak up {r['peak_up_hz']:.1f} Hz, "
                             f"down {r['peak_down_hz']:.1f} Hz, " +
                             (f"jump band {r['jump_down_sweep_hz']:.1f}–{r['jump_up_sweep_hz']:.1f} Hz "
                              f"({r['jump_separation_percent']:.1f} %)" if r["jump"] else "no jump"))
        if "sine40" in only:
            concealed = hinge.replace(K2=1.15 * hinge.K2, Fc=1.3 * hinge.Fc, s2=hinge.s1 + 0.9 * (hinge.s2 - hinge.s1))
            r = V.tip_sine(fixed, hinge, concealed, duration=0.3 if q else 0.6)
            P.tip_sine(r["_series"], r["nrmse"], tmp / "tip_sine_40hz.png")
            rep["sine40"] = r
            rep["figures"].append("tip_sine_40hz.png")
            lines += ["", f"40 Hz tip sine, {r['amplitude_N']} N: NRMSE of tip acceleration {100 * r['nrmse']:.2f} % "
                          f"against {r['recorded_from']}"]
        rep = _strip(rep)
        (tmp / "report.json").write_text(json.dumps(rep, indent=1))
        (tmp / "summary.txt").write_text("\n".join(lines) + "\n")
        if out.exists():
            shutil.rmtree(out)
        tmp.replace(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    if args.json:
        write_text_atomic(args.json, json.dumps(rep, indent=1))
    if getattr(args, "model_out", None):
        from .finfile import FinSpec, write_fin_model
        from .geometry import FinGeometry
        write_fin_model(FinSpec(args.model_out, args.modes_a, args.modes_b, True, 0.005, FinGeometry(), hinge),
                        args.model_out)
    print("\n".join(lines))
    print(f"wrote {out}/ ({', '.join(['report.json', 'summary.txt'] + rep['figures'])})")
    return 0


def _tables(lin):
    from .verify import PAPER_TABLE3, PAPER_TABLE4
    L = ["Table 4 analogue: first natural frequency, A clamped (Hz)",
         "  hinge | ours (reduced) | ours (full FE) | paper | ours vs paper"]
    for k in ("K1", "K2", "K3"):
        d = lin["fixed"][k]
        L.append(f"  {k}    | {d['reduced_hz'][0]:14.1f} | {d['full_hz'][0]:14.1f} | {PAPER_TABLE4[k]:5.1f} | "
                 f"{d['error_vs_paper_percent']:+6.1f} %")
    for tag in [t for t in ("free", "free_converged") if t in lin]:
        m = lin[tag]["K1"]["modes"]
        what = "the paper's reduction" if tag == "free" else "converged reduction (A modes added until within 1 % of the full FE model)"
        L += ["", f"Table 3 analogue: free–free frequencies (Hz), {m['A']} + {m['B']} modes, {what}; "
                  "paper in brackets; measured last",
              "  mode |        K1         |        K2         |        K3         | measured"]
        for i in range(6):
            row = f"  {i + 1:4d} |"
            for k in ("K1", "K2", "K3"):
                d = lin[tag][k]
                row += f" {d['reduced_hz'][i]:7.1f} [{PAPER_TABLE3[k][i]:7.1f}] |"
            meas = PAPER_TABLE3["measured"][i]
            L.append(row + (f" {meas:7.1f}" if meas else "     —"))
    L += ["", "MAC reduced vs full FE (w DOF): diagonal ≥ 0.9 / off-diagonal ≤ 0.1"]
    for tag in [t for t in ("fixed", "free", "free_converged") if t in lin]:
        for k in ("K1", "K2", "K3"):
            d = lin[tag][k]
            fail = d["modes_failing_diagonal"]
            L.append(f"  {tag:14s} ({d['modes']['A']} + {d['modes']['B']}) {k}: "
                     f"diagonal {'ok' if not fail else 'fails at modes ' + str(fail)}, "
                     f"largest off-diagonal {d['mac_offdiagonal_max']:.2f} (full FE AutoMAC "
                     f"{d['automac_offdiagonal_max']:.2f}); reduction error "
                     f"{max(abs(e) for e in d['reduction_error_percent']):.2f} % max over 6 modes")
    return L
