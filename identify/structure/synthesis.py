"""One run of the substructure synthesis: reduce, couple, solve, and
optionally the full model to compare with (frequencies, errors, MAC)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .coupling import Assembly, couple, recovery_matrix, reduce_all, solve, solve_full
from .mac import mac


def run(asm: Assembly, n_frequencies: int = 12, compare_full: bool = False) -> dict:
    reduced = reduce_all(asm)
    c = solve(couple(asm, reduced))
    n = min(max(n_frequencies, 1), c.size)
    f = c.frequencies_hz()
    res: dict[str, Any] = {
        "coupled": c,
        "json": {
            "frequencies_hz": [float(v) for v in f[:n]],
            "modes_used": {k: r.n_modes for k, r in reduced.items()},
            "interface_dof": {k: r.n_interface for k, r in reduced.items()},
            "fixed_interface_hz": {k: [float(v) for v in r.frequencies_hz()] for k, r in reduced.items()},
            "reduced_size": c.size,
            "rigid_body_modes": c.n_rigid,
            "dof_kept": {k: asm.parts[k].sub.note for k in reduced},
        },
    }
    if compare_full:
        assert c.omega2 is not None and c.Q is not None  # solve() sets both
        # shift below the lowest elastic eigenvalue: well conditioned with or without rigid modes
        lam = c.omega2[c.n_rigid] if c.n_rigid < c.size else 1.0
        w2, V, g, offsets = solve_full(asm, n, -0.1 * lam)
        T, _, _ = recovery_matrix(c)
        ff = np.sqrt(np.maximum(w2, 0)) / (2 * np.pi)
        ff[:c.n_rigid] = 0.0
        k = min(n, ff.size)
        M = mac(V[:, :k], T @ c.Q[:, :k])
        with np.errstate(divide="ignore", invalid="ignore"):
            err = np.where(ff[:k] > 0, (f[:k] / ff[:k] - 1) * 100, 0.0)
        res["json"].update({
            "full_model_hz": [float(v) for v in ff[:k]],
            "error_percent": [float(v) for v in err],
            "mac": [float(v) for v in np.diag(M)],
            "full_model_dof": int(V.shape[0]),
        })
        res["mac_matrix"] = M
        res["full_shapes"] = V[:, :k]
    return res
