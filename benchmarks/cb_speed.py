"""Craig–Bampton reduction of a ≥ 10^5-DOF plate against a full shift-invert
eigsh of the same number of modes, same run.

    .venv/bin/python benchmarks/cb_speed.py [--n 184] [--interface 100] [--modes 50]

Each side runs in its own subprocess so that its peak resident memory
(ru_maxrss, which includes the mesh both sides build) is its own. Prints
time, peak memory and the ratios; 'reduction + coupled solve' is the CB
reduction plus the dense eigensolution of the reduced system.

Both sides run with one BLAS thread (OPENBLAS_NUM_THREADS=1, override with
--blas-threads): on this shared 2-core machine OpenBLAS's threads spin
against the other jobs, and a 350×350 eigh took 8.3 s with 2 threads
against 0.024 s with 1.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def build(n, n_iface):
    import numpy as np
    from identify.structure.plate import PlateSpec, build_plate, nodes_on
    spec = PlateSpec(vertices=[[0, 0], [1.0, 0], [1.0, 1.0], [0, 1.0]], thickness=0.002, E=72e9, nu=0.33,
                     rho=2800.0, divisions=(n, n), element="quad", clamp=[[[0, 0], [0, 1.0]]])
    sub = build_plate(spec, "big")
    ids = nodes_on(sub.coords, sub.node_ids, [[1.0, 0], [1.0, 1.0]])
    ids = ids[np.linspace(0, ids.size - 1, n_iface).round().astype(int)]
    return sub, [[int(i), c] for i in ids for c in (3, 4, 5)]


def child(part, n, n_iface, modes):
    import numpy as np
    import scipy.linalg as la
    import scipy.sparse.linalg as spla
    sub, iface = build(n, n_iface)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    if part == "cb":
        from identify.structure.craig_bampton import reduce
        steps = {}
        r = reduce(sub, iface, modes=modes, timings=steps)
        t_red = time.perf_counter() - t
        t1 = time.perf_counter()
        w2 = la.eigh(r.Kr, r.Mr, eigvals_only=True)
        t_solve = time.perf_counter() - t1
        f = np.sqrt(w2[:modes]) / 2 / np.pi
        extra = {"t_reduce": t_red, "t_coupled_solve": t_solve, "reduced_size": r.size, "steps": steps}
    else:
        w2 = spla.eigsh(sub.K, k=modes, M=sub.M, sigma=0.0, which="LM", return_eigenvectors=True)[0]
        f = np.sqrt(np.sort(w2)) / 2 / np.pi
        extra = {}
    dt = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps(dict(part=part, dof=sub.n, time_s=dt, rss_mesh_mb=rss0 / 1024, peak_rss_mb=rss / 1024,
                          f1=float(f[0]), f10=float(f[min(9, f.size - 1)]), **extra)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=184, help="mesh divisions per side (184 → 101,568 DOF)")
    ap.add_argument("--interface", type=int, default=100, help="interface nodes (× 3 DOF)")
    ap.add_argument("--modes", type=int, default=50)
    ap.add_argument("--blas-threads", default="1")
    ap.add_argument("--child")
    a = ap.parse_args()
    if a.child:
        return child(a.child, a.n, a.interface, a.modes)
    res = {}
    for part in ("cb", "full"):
        out = subprocess.run([sys.executable, __file__, "--child", part, "--n", str(a.n), "--interface",
                              str(a.interface), "--modes", str(a.modes)], capture_output=True, text=True, check=True,
                             env=dict(os.environ, OPENBLAS_NUM_THREADS=a.blas_threads, OMP_NUM_THREADS=a.blas_threads))
        res[part] = json.loads(out.stdout.strip().splitlines()[-1])
    cb, full = res["cb"], res["full"]
    print(f"plate substructure: {cb['dof']} DOF, {3 * a.interface} interface DOF, {a.modes} modes, "
          f"{a.blas_threads} BLAS thread(s), load average {os.getloadavg()[0]:.1f}")
    print(f"CB reduction            {cb['t_reduce']:8.2f} s   ("
          + ", ".join(f"{k[:-2].replace('_', ' ')} {v:.1f} s" for k, v in cb["steps"].items()) + ")")
    print(f"CB reduction + solve    {cb['time_s']:8.2f} s   peak RSS {cb['peak_rss_mb']:8.0f} MB "
          f"(mesh alone {cb['rss_mesh_mb']:.0f} MB)   reduced size {cb['reduced_size']}")
    print(f"full eigsh, {a.modes} modes    {full['time_s']:8.2f} s   peak RSS {full['peak_rss_mb']:8.0f} MB "
          f"(mesh alone {full['rss_mesh_mb']:.0f} MB)")
    print(f"ratio full / (CB + solve): time {full['time_s'] / cb['time_s']:.2f}×, "
          f"peak memory {full['peak_rss_mb'] / cb['peak_rss_mb']:.2f}×")
    print(f"re-solving the reduced model (e.g. a new hinge stiffness): {cb['t_coupled_solve'] * 1e3:.0f} ms, "
          f"{full['time_s'] / cb['t_coupled_solve']:.0f}× faster than a new full eigsh")
    print(f"first mode: CB {cb['f1']:.4f} Hz, full {full['f1']:.4f} Hz; 10th: CB {cb['f10']:.3f}, full {full['f10']:.3f}")


if __name__ == "__main__":
    main()
