"""A free–free plate with known group factors, and its "measured" FRFs, for
the identify update tests (the paper's wing A has 105 DOF; so has this one)."""

from pathlib import Path

import numpy as np

from identify.modal.frf_io import FRF
from identify.modal.model_file import parse_model
from identify.modal.plate_case import PLATE_MODEL_TOML
from identify.modal.synthetic import receptance

PLATE_TOML = PLATE_MODEL_TOML + """
[update]
points = {points}
{extra}
"""

TRUE = np.array([1.2, 0.85, 1.1, 0.95])       # root.K, mid.K, tip.K, tip.M
FREQ = np.linspace(20.0, 700.0, 341)


def write_model(folder: Path, points=60, extra="") -> Path:
    p = Path(folder) / "model.toml"
    p.write_text(PLATE_TOML.format(points=points, extra=extra))
    return p


def plate_model(points=60, extra=""):
    import tomllib
    return parse_model(tomllib.loads(PLATE_TOML.format(points=points, extra=extra)), "model.toml", Path("."))


def w_rows(model, fraction):
    """Vertical (w) DOF spread over the plate: ``fraction`` of all DOF."""
    w = np.flatnonzero(model.sub.dof_map[:, 1] == 3)
    n = int(round(fraction * model.sub.n))
    return w[np.unique(np.round(np.linspace(0, w.size - 1, n)).astype(int))]


def true_frfs(model, rows, ref, freq=FREQ, noise=0.0, seed=1, factors=TRUE):
    K, M = model.matrices(factors)
    H = receptance(K, M, model.loss_factor, rows, ref, freq)
    if noise:
        rng = np.random.default_rng(seed)
        H = H * (1 + noise / np.sqrt(2) * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)))
    dm = model.sub.dof_map
    return [FRF("truth", (int(dm[r, 0]), int(dm[r, 1])), (int(dm[ref, 0]), int(dm[ref, 1])), freq, H[k],
                "receptance") for k, r in enumerate(rows)]
