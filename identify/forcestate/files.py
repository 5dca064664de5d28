"""Files of the force-state map: its grid as CSV and NPZ, and ``write_map``,
which writes those and the figures. Every file is written atomically
(:mod:`identify.atomic`): complete under its name, or not there."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import write_atomic, write_text_atomic
from .analysis import (
    ForceStateMap,
    ForceStateSamples,
    collect,
    damping_section,
    grid_map,
    stiffness_section,
)
from .figures import plot_damping, plot_map, plot_stiffness


def write_csv(s: ForceStateSamples, grid: ForceStateMap, path: Path, source="") -> Path:
    u = s.units
    T, V, F, C = grid.long_table()
    lines = [
        "# force-state map: bin means of the measured restoring "
        + ("moment f = M - J*theta_ddot" if s.rotational else "force f = F - J*x_ddot") + " (Eq. 2)",
        f"# source: {source}",
        f"# units: theta={u['theta']}, theta_dot={u['theta_dot']}, f_mean={u['f']}, count=samples",
        f"# coordinates: {'rotational (hinge)' if s.rotational else 'translational (tip)'}",
        f"# J: {s.J:.6g} {u['J']} ({'estimated' if s.fit.J_estimated else 'given'})",
        f"# frequency_hz: {'all' if s.frequency_filter is None else f'{s.frequency_filter:g}'}",
        f"# position: {'measured' if s.data.position_absolute else 'integrated; each segment mean set to 0'}",
        f"# grid: {grid.shape[0]} theta bins x {grid.shape[1]} theta_dot bins (bin centres); "
        "f_mean = nan where a bin is empty",
        "theta,theta_dot,f_mean,count",
    ]
    for t, v, f, c in zip(T, V, F, C):
        lines.append(f"{t:.8g},{v:.8g},{'nan' if not np.isfinite(f) else f'{f:.8g}'},{int(c)}")
    return write_text_atomic(path, "\n".join(lines) + "\n")


def write_npz(s: ForceStateSamples, grid: ForceStateMap, path: Path, source="") -> Path:
    u = s.units

    def writer(tmp):
        with open(tmp, "wb") as fh:
            _savez(fh, s, grid, u, source)
    return write_atomic(path, writer, make_parents=True)


def _savez(fh, s, grid, u, source):
    np.savez(fh, theta=grid.theta, theta_dot=grid.theta_dot, theta_edges=grid.theta_edges,
             theta_dot_edges=grid.theta_dot_edges, f_mean=grid.f_mean, count=grid.count,
             f_std=grid.f_std, f_filled=grid.f_filled, theta_mean=grid.theta_mean,
             theta_dot_mean=grid.theta_dot_mean, J=s.J, J_estimated=s.fit.J_estimated,
             frequency_hz=np.nan if s.frequency_filter is None else s.frequency_filter,
             rotational=s.rotational, source=str(source),
             units=np.array([f"{k}={v}" for k, v in
                             (("theta", u["theta"]), ("theta_dot", u["theta_dot"]),
                              ("f", u["f"]), ("J", u["J"]))]),
             elastic_knots=s.fit.knots, elastic_g=s.fit.g)


def write_map(rec, out_dir, *, frequency_hz=None, J=None, n=(41, 41)) -> list[Path]:
    """Write the force-state map and its sections for ``rec`` into ``out_dir``:
    force_state_map.png, stiffness_section.png, damping_section.png,
    force_state_map.csv and force_state_map.npz. All segments are pooled,
    or only the sine segments within 3 % of ``frequency_hz``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = collect(rec, J=J, frequency_hz=frequency_hz)
    grid = grid_map(s.q, s.qd, s.f, n=n, fill="hull")
    stiff = stiffness_section(s)
    damp = damping_section(s)
    return [
        plot_map(s, grid, out / "force_state_map.png"),
        plot_stiffness(s, stiff, out / "stiffness_section.png"),
        plot_damping(s, damp, out / "damping_section.png"),
        write_csv(s, grid, out / "force_state_map.csv", source=rec.source),
        write_npz(s, grid, out / "force_state_map.npz", source=rec.source),
    ]
