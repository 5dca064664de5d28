"""Calibration of ``identify explain --baseline FIN.toml`` on a population
of simulated fin recordings no one tuned the rule on: false discoveries on
nulls, detection and first-finding attribution on one-effect recordings,
each with its Wilson 95 % interval.

Issue 13's check (a null gives no finding; a concealed effect of 1-4 % is
named first and alone) is tested on a handful of fixed recordings
(tests/test_explain_fin.py); this is its population. Every recording is
simulated by identify.fin.concealed's "true fin" (its own step loop) under
a random tip force and explained with the nominal FIN_MODEL (the paper's
fin, 1 + 6 modes, Table 1's average hinge; 1 + 2 modes for a truncated
mode). Each draws, from its own seeded generator:

  conditions  sample rate 5120, 10000, 10240 or 20480 Hz; tip-force rms
              log-uniform 10..60 N (from inside the gap to well past s2);
              band from U(5, 20) Hz to U(0.25, 0.45)*fs; sensor noise
              U(0.5, 2) % of each channel's rms; 1 s record.
  departures  of the recording from the model, each with probability 1/2
              (what a real test has and the model does not):
    zeta      the fin's modal damping ratio x log-U(0.8, 1.25): the FE's
              0.5 % is a guess, and a real structure's damping is known to
              +-25 % at best;
    hinge     the hinge's eight parameters within the fit's uncertainty:
              K1 K2 K3 C1 Fc P x (1 + 0.5 % N(0,1)), s1 s2 + 0.05 mrad
              N(0,1) (identify fit's standard errors are 0.05-0.6 % of
              the values: benchmarks/fit_coverage.py);
    steps     a continuous true fin: its linear structure pre-warped
              (identify.explain.fin_stepping.prewarped: modes stepped at
              their continuous frequencies) and stepped 4x finer than the
              model, so the hinge's switching is resolved 4x finer too (the
              model's own time-step error is then in the misfit; the
              truncated-mode case's true fin is not pre-warped);
    chain     sensor filters the model does not have: an IEPE
              accelerometer's first-order high-pass at U(0.3, 2) Hz, a
              charge amplifier's at U(0.05, 0.5) Hz on the force, and a
              laser's second-order Butterworth low-pass at U(20, 50) kHz
              whose low-frequency group delay is documented as the
              channel's ``latency_s`` (as a data sheet gives it; explain
              undoes it, the rest of the filter's phase and gain remains).
  effects     (the rest of the population) one of identify.fin.concealed's
              EFFECTS on top, its amount scaled (one pilot simulation) to
              a target size U(1, 4) % of the recorded displacement (rms of
              the difference from the same record without it):
              interface_stiffness (either sign), nonproportional_damping,
              cubic_stiffness (either sign), sensor_delay (laser lag), and
              truncated_mode (the true fin has 4 more modes of B than the
              1 + 2 model; its size is what the structure gives).

Reported: false discoveries on nulls - a physics finding, or a
parameter_error claim the recording's departures do not bear out (right:
the parameter was departed, same sign, within half the departure plus
0.5 % / 0.05 mrad / 0.5 % of |P|; a zeta departure named as zeta is a
true statement, not a false discovery) - by departure; detection (any finding) and attribution (the
first finding is the concealed entry; truncated_mode -> unmodelled_mode)
and "alone" on effect recordings whose size is in 1-4 %; per-recording rows
in CSV.

Run:    .venv/bin/python benchmarks/explain_fin_calibration.py --n 120 --workers 2 --out /tmp/fin_cal.csv
Again:  .venv/bin/python benchmarks/explain_fin_calibration.py --summary /tmp/fin_cal.csv
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import multiprocessing as mp  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import dataclass, fields, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "fixtures"))

from explain_calibration import rate, read_rows, write_csv  # noqa: E402
from make_fin_recordings import CASES, spec  # noqa: E402

from identify.explain.fin_baseline import explain_fin  # noqa: E402
from identify.explain.fin_output import build  # noqa: E402
from identify.explain.fin_stepping import prewarped  # noqa: E402
from identify.fin.concealed import Drive, fin_recording  # noqa: E402
from identify.fin.finfile import FinSpec  # noqa: E402
from identify.fin.sampling import steps_for  # noqa: E402

RATES = (5120.0, 10000.0, 10240.0, 20480.0)
LEVEL_N = (10.0, 60.0)
NOISE = (0.005, 0.02)
SIZE = (0.01, 0.04)
DURATION_S = 1.0
DEPARTURES = ("zeta", "hinge", "steps", "chain")
EFFECTS = ("interface_stiffness", "nonproportional_damping", "cubic_stiffness", "sensor_delay",
           "truncated_mode")
FINDS = {"truncated_mode": "unmodelled_mode"}
SIGNED = ("interface_stiffness", "cubic_stiffness")


def plan(n, seed, null_share):
    n_null = int(round(n * null_share))
    kinds = ["null"] * n_null + [EFFECTS[k % len(EFFECTS)] for k in range(n - n_null)]
    rng = np.random.default_rng(seed)
    rng.shuffle(kinds)
    return [{"i": i, "kind": k, "seed": int(seed * 1000 + i)} for i, k in enumerate(kinds)]


def draw(s):
    """Conditions and departures of one recording (its own generator)."""
    rng = np.random.default_rng(s["seed"])
    fs = float(rng.choice(RATES))
    c = {"fs": fs, "level_n": float(np.exp(rng.uniform(*np.log(LEVEL_N)))),
         "band_lo": float(rng.uniform(5.0, 20.0)), "band_hi": float(rng.uniform(0.25, 0.45) * fs),
         "noise": float(rng.uniform(*NOISE)), "size_target": float(rng.uniform(*SIZE))}
    dep = {d: bool(rng.random() < 0.5) for d in DEPARTURES}
    c["departures"] = "+".join(d for d in DEPARTURES if dep[d]) or "none"
    c["zeta_factor"] = float(np.exp(rng.uniform(np.log(0.8), np.log(1.25)))) if dep["zeta"] else 1.0
    c["hinge_rel"] = rng.standard_normal(6).tolist() if dep["hinge"] else None
    c["hinge_s"] = rng.standard_normal(2).tolist() if dep["hinge"] else None
    c["steps_factor"] = 4 if dep["steps"] else 1
    c["chain"] = ({"iepe_hz": float(rng.uniform(0.3, 2.0)), "charge_hz": float(rng.uniform(0.05, 0.5)),
                   "laser_hz": float(rng.uniform(20e3, 50e3))} if dep["chain"] else None)
    c["sign"] = float(rng.choice([-1.0, 1.0]))
    return c


@dataclass
class PrewarpedSpec(FinSpec):
    """A FIN_MODEL whose structure is pre-warped for its Newmark step: its
    linear modes stepped at their continuous frequencies (a continuous
    fin, as far as its linear structure goes)."""
    step_h: float = 0.0

    def build(self):
        return prewarped(FinSpec.build(self), self.hinge.K2, self.step_h)


def true_spec(model_spec, c):
    h = model_spec.hinge
    if c["hinge_rel"] is not None:
        rel = dict(zip(("K1", "K2", "K3", "C1", "Fc", "P"), c["hinge_rel"]))
        h = h.replace(**{k: getattr(h, k) * (1 + 0.005 * v) for k, v in rel.items()},
                      s1=h.s1 + 5e-5 * c["hinge_s"][0], s2=h.s2 + 5e-5 * c["hinge_s"][1])
    ts = replace(model_spec, hinge=h, zeta=model_spec.zeta * c["zeta_factor"])
    if c["steps_factor"] > 1:
        h_true = 1.0 / (c["steps_factor"] * steps_for(c["fs"]) * c["fs"])
        ts = PrewarpedSpec(**{f.name: getattr(ts, f.name) for f in fields(FinSpec)}, step_h=h_true)
    return ts


def _highpass(x, fs, fc):
    from scipy.signal import butter, sosfilt
    return sosfilt(butter(1, fc, btype="high", fs=fs, output="sos"), x)


def _analog_lowpass(x, fs, fc):
    """Second-order Butterworth (analog) low-pass, its response applied on
    the zero-padded spectrum (the corner is above Nyquist)."""
    n = len(x)
    nfft = 2 * n
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    s = 2j * np.pi * f / (2 * np.pi * fc)
    H = 1.0 / (s * s + np.sqrt(2.0) * s + 1.0)
    return np.fft.irfft(np.fft.rfft(x, nfft) * H, nfft)[:n]


def apply_chain(rec, c):
    ch = c["chain"]
    if ch is None:
        return rec
    fs = rec.sample_rate_hz
    chans = dict(rec.channels)
    chans["acceleration"] = _highpass(chans["acceleration"], fs, ch["iepe_hz"])
    chans["force"] = _highpass(chans["force"], fs, ch["charge_hz"])
    chans["displacement"] = _analog_lowpass(chans["displacement"], fs, ch["laser_hz"])
    cal = {k: dict(v) for k, v in rec.calibration.items()}
    # the data sheet's latency: the Butterworth's group delay at DC, sqrt(2)/wc
    cal.setdefault("displacement", {})["latency_s"] = np.sqrt(2.0) / (2 * np.pi * ch["laser_hz"])
    return replace(rec, channels=chans, calibration=cal)


def _size(rec, clean):
    d = rec.channels["displacement"] - clean.channels["displacement"]
    return float(np.std(d) / np.std(clean.channels["displacement"]))


def recording(s, c):
    """The recording of plan entry ``s`` under conditions ``c``, its model
    spec, the effect's amount and achieved size."""
    kind = s["kind"]
    mb = CASES[kind][1] if kind in CASES else 6
    model_spec = spec(mb)
    ts = true_spec(model_spec, c)
    drive = Drive(fs=c["fs"], duration_s=DURATION_S, level_n=c["level_n"],
                  band_hz=(c["band_lo"], c["band_hi"]), noise=c["noise"],
                  oversample=c["steps_factor"] * steps_for(c["fs"]))
    seed = s["seed"]
    if kind == "null":
        rec = fin_recording(ts, "none", 0.0, seed=seed, drive=drive)
        return apply_chain(rec, c), model_spec, 0.0, 0.0
    clean = fin_recording(ts, "none", 0.0, seed=seed, drive=drive)
    amount = CASES[kind][0] * (c["sign"] if kind in SIGNED else 1.0)
    rec = fin_recording(ts, kind, amount, seed=seed, drive=drive)
    size = _size(rec, clean)
    if kind != "truncated_mode" and size > 0:
        amount *= c["size_target"] / size
        rec = fin_recording(ts, kind, amount, seed=seed, drive=drive)
        size = _size(rec, clean)
    return apply_chain(rec, c), model_spec, amount, size


def truth_changes(c, model_spec) -> dict:
    """The recording's actual departures of the model's parameters: zeta
    and K1 K2 K3 C1 Fc relative, P, s1, s2, gap absolute."""
    h = model_spec.hinge
    out = {"zeta": c["zeta_factor"] - 1.0}
    if c["hinge_rel"] is not None:
        for k, v in zip(("K1", "K2", "K3", "C1", "Fc", "P"), c["hinge_rel"]):
            out[k] = 0.005 * v * (abs(h.P) if k == "P" else 1.0)
        out["s1"], out["s2"] = 5e-5 * c["hinge_s"][0], 5e-5 * c["hinge_s"][1]
        out["gap"] = out["s2"] - out["s1"]
    return out


def claims(params, c, model_spec) -> str:
    """Each named parameter: claimed change, and 'right' when the
    recording's parameter was departed that way (sign, and within half the
    departure plus 0.5 % / 0.05 mrad / 0.5 % of |P|), else 'wrong'."""
    truth = truth_changes(c, model_spec)
    P0 = abs(model_spec.hinge.P)
    out = []
    for k in params["off"]:
        ch = params["changes"][k]
        claimed = ch["relative"] if ch["relative"] is not None else ch["change"]
        tol = {"s1": 5e-5, "s2": 5e-5, "gap": 5e-5, "P": 0.005 * P0}.get(k, 0.005)
        t = truth.get(k, 0.0)
        ok = t != 0.0 and np.sign(t) == np.sign(claimed) and abs(claimed - t) <= 0.5 * abs(t) + tol
        out.append(f"{k}:{claimed:.3g}:{'right' if ok else 'wrong'}")
    return ";".join(out)


def run_one(s):
    row = {"i": s["i"], "kind": s["kind"], "seed": s["seed"]}
    try:
        c = draw(s)
        row.update({k: v for k, v in c.items() if not isinstance(v, (list, dict)) and v is not None})
        if c["chain"]:
            row.update(c["chain"])
        t0 = time.perf_counter()
        rec, model_spec, amount, size = recording(s, c)
        row["amount"], row["size"] = amount, size
        t1 = time.perf_counter()
        res = explain_fin(rec, model_spec)
        d = build(res)
        row["t_sim_s"], row["t_explain_s"] = t1 - t0, time.perf_counter() - t1
        f = d["findings"]
        row["findings"] = ";".join(x["physics"] for x in f)
        row["first"] = f[0]["physics"] if f else ""
        row["gains"] = ";".join(f"{x['heldout_gain']:.3f}" for x in f)
        row["p_values"] = ";".join(f"{x['p_value']:.2g}" for x in f)
        pe = next((x for x in f if x["physics"] == "parameter_error"), None)
        row["parameter_error"] = pe["parameters"]["summary"] if pe else ""
        row["pe_claims"] = claims(pe["parameters"], c, model_spec) if pe else ""
        row["rejected"] = ";".join(r["physics"] for r in d["rejected"])
        row["baseline_nrmse_disp"] = d["baseline"]["nrmse"]["displacement"]
        row["baseline_nrmse_acc"] = d["baseline"]["nrmse"]["acceleration"]
        return row, None
    except Exception:                                   # noqa: BLE001
        return row, traceback.format_exc()


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return v


def summarize(rows, out=print):
    rows = [{k: (_num(v) if k not in ("findings", "first", "kind", "departures", "parameter_error", "pe_claims",
                                       "rejected", "gains", "p_values") else (v or "")) for k, v in r.items()}
            for r in rows]
    nulls = [r for r in rows if r["kind"] == "null"]
    effs = [r for r in rows if r["kind"] != "null"]
    for r in rows:
        cl = str(r.get("pe_claims") or "")
        r["wrong_claims"] = [x.split(":")[0] for x in cl.split(";") if x.endswith(":wrong")]
        r["physics_found"] = [x for x in r["findings"].split(";") if x and x != "parameter_error"]
        r["false"] = bool(r["physics_found"] or r["wrong_claims"])
    out("")
    out("== explain --baseline FIN.toml: calibration ==")
    fd = [r for r in nulls if r["false"]]
    out(f"false discoveries on nulls: {rate(len(fd), len(nulls))}   (target <= 5 %; a physics finding, "
        "or a parameter_error naming a parameter the recording did not depart that way)")
    ph = [r for r in nulls if r["physics_found"]]
    out(f"  nulls with a physics finding: {rate(len(ph), len(nulls))}")
    wc = [r for r in nulls if r["wrong_claims"]]
    out(f"  nulls with a wrong parameter claim: {rate(len(wc), len(nulls))}"
        + (" (" + ", ".join(f"{k} x{v}" for k, v in Counter(k for r in wc for k in r["wrong_claims"]).most_common())
           + ")" if wc else ""))
    rc = [r for r in nulls if r.get("pe_claims") and not r["wrong_claims"]]
    out(f"  nulls with parameter_error whose every claim is a real departure: {len(rc)} "
        f"({', '.join(str(r['pe_claims']) for r in rc)})")
    if fd:
        out("  found on nulls: " + ", ".join(f"{k} x{v}" for k, v in
                                              Counter(r["findings"] for r in fd).most_common()))
        for r in fd:
            out(f"    #{int(r['i'])}: {r['findings']} {r.get('pe_claims') or ''} gain {r['gains']} p {r['p_values']} "
                f"[{r['departures']}; fs {r['fs']:g}, {r['level_n']:.0f} N, noise {100 * r['noise']:.2f} %]"
                + (f" ({r['parameter_error']})" if r.get("parameter_error") else ""))
    out("  by departure (nulls with it: false discoveries):")
    for dpt in DEPARTURES + ("none",):
        sub = [r for r in nulls if (dpt in r["departures"].split("+"))]
        out(f"    {dpt:6s} {rate(sum(r['false'] for r in sub), len(sub))}")
    for dpt in DEPARTURES:
        sub = [r for r in nulls if r["departures"] == dpt]
        if sub:
            out(f"    {dpt} alone: {rate(sum(r['false'] for r in sub), len(sub))}")
    inb = [r for r in effs if SIZE[0] <= r["size"] <= SIZE[1]]
    out(f"effect recordings: {len(effs)}, of them {len(inb)} with size in {100 * SIZE[0]:g}-{100 * SIZE[1]:g} % "
        f"(sizes {100 * min((r['size'] for r in effs), default=0):.2f}-"
        f"{100 * max((r['size'] for r in effs), default=0):.2f} %)")
    det = [r for r in inb if r["first"]]
    out(f"detection (size 1-4 %): {rate(len(det), len(inb))}")
    att = [r for r in det if r["first"] == FINDS.get(r["kind"], r["kind"])]
    out(f"attribution (first finding right, of detected): {rate(len(att), len(det))}")
    alone = [r for r in att if r["findings"] == r["first"]]
    out(f"alone (right and the only finding, of right): {rate(len(alone), len(att))}")
    out("  per effect: detected / first right / alone")
    for e in EFFECTS:
        sub = [r for r in inb if r["kind"] == e]
        if not sub:
            continue
        right = [r for r in sub if r["first"] == FINDS.get(e, e)]
        out(f"    {e:24s} {sum(bool(r['first']) for r in sub)}/{len(sub)}  {len(right)}/{len(sub)}  "
            f"{sum(r['findings'] == r['first'] for r in right)}/{len(sub)}")
    wrong = [r for r in inb if r["first"] != FINDS.get(r["kind"], r["kind"])]
    for r in wrong:
        out(f"    miss #{int(r['i'])} {r['kind']} (size {100 * r['size']:.2f} %): found '{r['findings']}' "
            f"[{r['departures']}; fs {r['fs']:g}, {r['level_n']:.0f} N, noise {100 * r['noise']:.2f} %]")
    te = [r["t_explain_s"] for r in rows if isinstance(r.get("t_explain_s"), float)]
    if te:
        out(f"explain wall time per recording: median {np.median(te):.1f} s, max {max(te):.1f} s")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=120, help="recordings (default 120)")
    ap.add_argument("--null-share", type=float, default=0.6, help="share of nulls (default 0.6)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--only", choices=("null", "effect"), default=None)
    ap.add_argument("--out", default="/tmp/explain_fin_calibration.csv", help="per-recording rows (CSV)")
    ap.add_argument("--summary", metavar="CSV", nargs="+", help="only print the summary of saved CSV(s)")
    a = ap.parse_args(argv)
    sys.stdout.reconfigure(line_buffering=True)
    if a.summary:
        summarize(read_rows(a.summary))
        return 0
    specs = plan(a.n, a.seed, a.null_share)
    if a.only:
        specs = [s for s in specs if (s["kind"] == "null") == (a.only == "null")]
    n_null = sum(s["kind"] == "null" for s in specs)
    print(f"explain --baseline FIN.toml calibration: {len(specs)} recordings ({n_null} null, "
          f"{len(specs) - n_null} with one effect), seed {a.seed}, {a.workers} worker(s); fs {RATES}, "
          f"level {LEVEL_N} N rms, noise {100 * NOISE[0]:g}-{100 * NOISE[1]:g} %, departures "
          f"{'/'.join(DEPARTURES)} each p = 1/2, effect size {100 * SIZE[0]:g}-{100 * SIZE[1]:g} %")
    print(f"load average at start: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    t0 = time.perf_counter()
    rows, failures = [], []

    def finish(k, row, err):
        (failures.append((row, err)) if err else rows.append(row))
        if k % 5 == 0 or k == len(specs):
            el = time.perf_counter() - t0
            print(f"  {k}/{len(specs)} recordings, {el:.0f} s, eta {el / k * (len(specs) - k):.0f} s, "
                  f"load {os.getloadavg()[0]:.2f}", file=sys.stderr, flush=True)
            write_csv(sorted(rows, key=lambda r: r["i"]), a.out)

    if a.workers > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        with ProcessPoolExecutor(a.workers, mp_context=mp.get_context("fork")) as pool:
            futs = [pool.submit(run_one, s) for s in specs]
            for k, fu in enumerate(as_completed(futs), 1):
                finish(k, *fu.result())
    else:
        for k, s in enumerate(specs, 1):
            finish(k, *run_one(s))
    rows.sort(key=lambda r: r["i"])
    write_csv(rows, a.out)
    el = time.perf_counter() - t0
    print(f"ran {len(rows)} recordings in {el:.0f} s wall ({el * a.workers / max(len(specs), 1):.1f} s per "
          f"recording per worker); {len(failures)} failed; load average at end "
          f"{os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}; rows in {a.out}")
    for row, err in failures[:5]:
        print(f"  failed #{row['i']} ({row['kind']}): {err.strip().splitlines()[-1]}")
    if rows:
        summarize(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
