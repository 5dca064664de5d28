"""A small simulated test campaign: run files with a known hinge trend."""

from __future__ import annotations

import dataclasses

import numpy as np
from datetime import datetime, timedelta, timezone

from identify.hinge import paper_hinge
from identify.runfile import write_run
from identify.synthetic import make_stepped_sine

#: K1 grows by this fraction of its start value from the first run to the last.
K1_CHANGE = 0.20
START = datetime(2026, 3, 2, 9, 0, tzinfo=timezone.utc)


def k1_of(i, n):
    base = paper_hinge(None).K1
    return base * (1 + K1_CHANGE * i / (n - 1))


def write_campaign(folder, n=24, *, corrupt=2):
    """``n`` short stepped-sine runs (30 Hz, three levels, half-second
    dwells: about a second to fit), K1 rising linearly, one a day, two hinge
    builds, a temperature; plus ``corrupt`` damaged files."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = dataclasses.replace(paper_hinge(None), K1=k1_of(i, n))
        rec = make_stepped_sine(params=p, frequencies_hz=(30.0,), levels=(2.0, 4.0, 6.0),
                                sample_rate_hz=2000.0, min_duration_s=0.5, settle_s=0.2, rest_s=0.1,
                                seed=100 + i)
        path = folder / f"run{i:02d}.h5"
        plan = {"name": "short-stepped-sine", "specimen": f"fin-{i % 3}",
                "metadata": {"hinge_build": "A" if i < n // 2 else "B", "temperature_c": 20.0 + i % 4}}
        sensors = {"force": {"serial": f"F{1000 + i % 2}", "model": "208C02"},
                   "displacement": {"serial": "L77"}}
        write_run(path, rec, plan=plan, sensors=sensors,
                  start_time=(START + timedelta(days=i)).isoformat().replace("+00:00", "Z"))
        paths.append(path)
    bad = []
    if corrupt >= 1:
        b = folder / "zz_truncated.h5"
        b.write_bytes(paths[0].read_bytes()[:3000])
        bad.append(b)
    if corrupt >= 2:
        b = folder / "zz_no_sine.csv"
        # Readable, but random noise: no sine segment to fit.
        rng = np.random.default_rng(7)
        rows = "".join(f"{k / 1000},{f:.6g},{x:.6g}\n" for k, (f, x) in
                       enumerate(zip(rng.normal(0, 5, 2000), rng.normal(0, 1e-3, 2000))))
        b.write_text("time [s],force [N],displacement [m]\n" + rows)
        bad.append(b)
    return paths, bad


N_RUNS = 24
BOOT = "10"
_CACHE: dict = {}


def local_batch(tmp_path_factory):
    """The campaign and one local ``identify batch`` over it, made once per
    test session (several test files compare against it)."""
    if "out" not in _CACHE:
        from identify.cli import main
        root = tmp_path_factory.mktemp("campaign")
        paths, bad = write_campaign(root / "runs", N_RUNS)
        out = root / "results"
        rc = main(["batch", str(root / "runs"), "--out", str(out), "--workers", "2",
                   "--bootstrap", BOOT, "--seed", "0"])
        assert rc == 0
        _CACHE.update(root=root, paths=paths, bad=bad, out=out)
    return _CACHE
