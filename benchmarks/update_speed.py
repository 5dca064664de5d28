"""identify update on a 10^4-DOF substructure, 20 groups, 30 measured rows,
400 frequency points: the product's H_A (modes + residual, projected group
matrices) against a direct sparse LU of the dynamic stiffness at every
frequency point and iteration, same run, same measured data, same points.

    .venv/bin/python benchmarks/update_speed.py [--nx 70 --ny 46] [--rows 30] [--points 400]

The "measured" FRFs are those of the same plate with known group factors
(±15 %), noise-free, computed once by the parent. Each side runs in its own
subprocess so that its peak resident memory (ru_maxrss) is its own, with
one BLAS thread (OPENBLAS_NUM_THREADS=1, --blas-threads to change). Prints
time, peak memory, iterations, the largest factor error of each side and
the largest difference between the two sides' factors.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def model(nx, ny, points):
    from identify.modal.model_file import parse_model
    Lx, Ly = 0.6, 0.4
    groups = []
    for i in range(5):
        for j in range(4):
            groups.append({"name": f"g{i}{j}", "region": [[i * Lx / 5, j * Ly / 4], [(i + 1) * Lx / 5, (j + 1) * Ly / 4]]})
    doc = {"model": {"name": "big", "loss_factor": 0.01,
                     "plate": {"vertices": [[0, 0], [Lx, 0], [Lx, Ly], [0, Ly]], "thickness": 0.002, "E": 7e10,
                               "nu": 0.3, "rho": 2700.0, "divisions": [nx, ny], "element": "tria"}},
           "group": groups, "update": {"points": points, "tolerance": 1e-6, "max_iterations": 30}}
    return parse_model(doc, "benchmark", Path("."))


def truth(n):
    import numpy as np
    return 1.0 + 0.15 * np.sin(1.7 * np.arange(n) + 0.3)


def make_data(a, path):
    """Measured FRFs of the true model. With --data-by modes (for the largest
    sizes on a loaded machine) they come from all modes up to 10× the band
    plus the second-order residual: not exact receptances of the model, but
    both sides update against the same data, so their factors are comparable."""
    import numpy as np

    from identify.modal.synthetic import receptance
    m = model(a.nx, a.ny, a.points)
    w = np.flatnonzero(m.sub.dof_map[:, 1] == 3)
    rng = np.random.default_rng(3)
    rows = np.sort(rng.choice(w, a.rows, replace=False))
    ref = int(rows[a.rows // 3])
    f = np.linspace(a.f_min, a.f_max, a.points)
    K, M = m.matrices(truth(len(m.parameters)))
    t = time.perf_counter()
    if a.data_by == "direct":
        H = receptance(K, M, m.loss_factor, rows, ref, f)
    else:
        from identify.modal.rfm import ModalFRF
        e = ModalFRF(None, 10.0 * a.f_max, True)
        cols = np.unique(np.r_[rows, ref])
        e.prepare(K, M, [], m.loss_factor, cols, 2 * np.pi * a.f_max)
        pos = {int(r): k for k, r in enumerate(cols)}
        ri, jc = np.array([pos[int(r)] for r in rows]), pos[ref]
        H = np.column_stack([(e.Bc @ e._C(2 * np.pi * fk))[ri, jc] for fk in f])
    np.savez(path, H=H, rows=rows, ref=ref, f=f)
    return m.sub.n, time.perf_counter() - t


def child(part, a, data):
    import numpy as np

    from identify.modal.rfm import DirectFRF, MeasuredColumn, MeasuredSet, ModalFRF, update
    m = model(a.nx, a.ny, a.points)
    d = np.load(data)
    meas = MeasuredSet(d["f"], [MeasuredColumn(int(d["ref"]), d["rows"], d["H"])], ["benchmark"])
    # every point of the axis is used (no resonance on it is excluded), so
    # both sides see exactly the same equations: the axis is the 400 points
    idx = np.arange(d["f"].size)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    cpu0 = time.process_time()
    if part == "direct-sample":
        # the baseline's cost per frequency point and iteration, timed on
        # a.baseline_points of the points (same code path as a full run)
        eng = DirectFRF()
        K, M = m.matrices(np.ones(len(m.parameters)))
        eng.prepare(K, M, m.parameters, m.loss_factor, np.unique(np.r_[d["rows"], d["ref"]]), 0)
        cols = np.unique(np.r_[d["rows"], d["ref"]])
        pos = {int(r): k for k, r in enumerate(cols)}
        mc = [(np.array([pos[int(r)] for r in d["rows"]]), pos[int(d["ref"])])]
        sel = np.linspace(0, d["f"].size - 1, a.baseline_points).round().astype(int)
        for k in sel:
            eng.at(2 * np.pi * d["f"][k], mc, [d["H"][:, k]])
        dt = time.perf_counter() - t
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(json.dumps(dict(part=part, dof=m.sub.n, time_per_point_s=dt / sel.size,
                              cpu_per_point_s=(time.process_time() - cpu0) / sel.size, points_timed=int(sel.size),
                              rss_model_mb=rss0 / 1024, peak_rss_mb=rss / 1024)))
        return
    eng = ModalFRF(None, 2.5 * a.f_max, True) if part == "modal" else DirectFRF()
    r = update(m, meas, eng, idx)
    dt = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    err = float(np.max(np.abs(r.factors / truth(len(m.parameters)) - 1)))
    extra = {"modes": int(eng.lam.size)} if part == "modal" else {}
    print(json.dumps(dict(part=part, dof=m.sub.n, time_s=dt, cpu_s=time.process_time() - cpu0, rss_model_mb=rss0 / 1024, peak_rss_mb=rss / 1024,
                          iterations=r.iterations, converged=r.converged, max_factor_error=err,
                          factors=r.factors.tolist(), timings=r.timings, **extra)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nx", type=int, default=70)
    ap.add_argument("--ny", type=int, default=46)
    ap.add_argument("--rows", type=int, default=30)
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--f-min", type=float, default=5.0)
    ap.add_argument("--f-max", type=float, default=400.0)
    ap.add_argument("--child", choices=["modal", "direct", "direct-sample"])
    ap.add_argument("--data")
    ap.add_argument("--only", choices=["modal", "direct"], help="run one side (for profiling)")
    ap.add_argument("--baseline-points", type=int, default=0,
                    help="time the baseline on this many points of one iteration and extrapolate to the "
                         "modal side's iterations × all points, instead of running it in full")
    ap.add_argument("--data-by", choices=["direct", "modes"], default="direct")
    ap.add_argument("--blas-threads", default="1",
                    help="BLAS threads of each side (default 1: the product's per-point products are small, "
                         "and two threads on a shared 2-core machine made them 30x slower)")
    a = ap.parse_args()
    if a.child:
        return child(a.child, a, a.data)
    with tempfile.TemporaryDirectory() as tmp:
        data = str(Path(tmp) / "meas.npz")
        n, tgen = make_data(a, data)
        print(f"plate {n} DOF, 20 groups, {a.rows} measured rows, {a.points} points {a.f_min:g}–{a.f_max:g} Hz "
              f"(measured data by {a.data_by}: {tgen:.1f} s)")
        res = {}
        for part in ((a.only,) if a.only else ("modal", "direct")):
            args = [sys.executable, __file__, "--child", part, "--data", data]
            if part == "direct" and a.baseline_points:
                args[3] = "direct-sample"
            for k in ("nx", "ny", "rows", "points", "f_min", "f_max", "baseline_points", "data_by"):
                args += [f"--{k.replace('_', '-')}", str(getattr(a, k))]
            out = subprocess.run(args, capture_output=True, text=True, check=True,
                                 env=dict(os.environ, OPENBLAS_NUM_THREADS=a.blas_threads,
                                          OMP_NUM_THREADS=a.blas_threads))
            res[part] = json.loads(out.stdout.strip().splitlines()[-1])
    import numpy as np
    if a.only:
        print(res[a.only])
        return
    mo, di = res["modal"], res["direct"]
    if a.baseline_points:
        di["time_s"] = di["time_per_point_s"] * a.points * mo["iterations"]
        print(f"modes ({mo['modes']}) + residual  {mo['time_s']:8.2f} s   peak RSS {mo['peak_rss_mb']:7.0f} MB "
              f"(model alone {mo['rss_model_mb']:.0f} MB)   {mo['iterations']} iterations   max factor error "
              f"{mo['max_factor_error']:.2e}")
        print(f"direct LU per point   {di['time_per_point_s']:.3f} s per point (timed on {di['points_timed']}) × "
              f"{a.points} points × {mo['iterations']} iterations = {di['time_s']:.0f} s (extrapolated)   "
              f"peak RSS {di['peak_rss_mb']:7.0f} MB")
        print(f"time ratio direct/modal: {di['time_s'] / mo['time_s']:.1f}x (baseline extrapolated);  peak RSS ratio "
              f"{di['peak_rss_mb'] / mo['peak_rss_mb']:.2f}")
    else:
        for r, name in ((mo, f"modes ({mo['modes']}) + residual"), (di, "direct LU per point  ")):
            print(f"{name}  {r['time_s']:8.2f} s   peak RSS {r['peak_rss_mb']:7.0f} MB (model alone "
                  f"{r['rss_model_mb']:.0f} MB)   {r['iterations']} iterations   max factor error "
                  f"{r['max_factor_error']:.2e}")
        print(f"time ratio direct/modal: {di['time_s'] / mo['time_s']:.1f}x;  peak RSS ratio "
              f"{di['peak_rss_mb'] / mo['peak_rss_mb']:.2f};  max |factor difference| "
              f"{np.max(np.abs(np.array(mo['factors']) - np.array(di['factors']))):.2e}")
    print(f"CPU seconds: modal {mo['cpu_s']:.1f}, direct "
          + (f"{di['cpu_per_point_s']:.3f} per point" if a.baseline_points else f"{di['cpu_s']:.1f}"))
    print("modal side timings:", {k: round(v, 2) for k, v in mo["timings"].items()})


if __name__ == "__main__":
    main()
