"""The model file of ``identify update`` (TOML) and its parameter groups.

One substructure (the same model keys as a ``[substructure.NAME]`` table of
``identify synth``: ``plate``, ``mass`` + ``stiffness`` MatrixMarket, or
``op4`` + ``bdf``; ``fixed``), a loss factor, ``[[group]]`` tables and an
``[update]`` table. Groups may also come from a separate file (``--groups``).
Read strictly: a key the format does not have is an error.

A group scales part of the model: K = K₀ + Σ (pᵢ − 1) Kᵢ, M = M₀ + Σ (qⱼ − 1) Mⱼ,
where Kᵢ, Mⱼ are the group's contribution to K₀, M₀ (the updated factors
p, q are 1 for the unchanged model). On a built-in plate a group is a set of
elements (``elements`` = 0-based element numbers, ``region`` = a box
[[x_min, y_min], [x_max, y_max]] holding the element centroids, or
``polygon``); on an imported model it is one MatrixMarket file per matrix.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import tomllib

from ..structure.errors import ModelError
from ..structure.importers import load_mtx, load_op4, read_mtx
from ..structure.model import Substructure
from ..structure.plate import KEPT, PlateSpec, build_plate, mesh_outline
from ..tomlkeys import strict_keys

TOP_KEYS = {"model", "group", "update"}
MODEL_KEYS = {"name", "plate", "mass", "stiffness", "dof_map", "nodes", "op4", "bdf", "op4_stiffness",
              "op4_mass", "fixed", "loss_factor"}
PLATE_KEYS = {"vertices", "thickness", "E", "nu", "rho", "divisions", "element", "size", "clamp",
              "first_node_id"}
GROUP_KEYS = {"name", "elements", "region", "polygon", "parameters", "stiffness", "mass"}
UPDATE_KEYS = {"points", "exclude_widths", "tolerance", "max_iterations", "regularisation", "rule",
               "f_min_hz", "f_max_hz", "modes", "residual", "ema"}
UPDATE_DEFAULTS = {"points": 60, "exclude_widths": 3.0, "tolerance": 1e-6, "max_iterations": 30,
                   "regularisation": "tsvd", "rule": "gcv", "f_min_hz": None, "f_max_hz": None,
                   "modes": None, "residual": True, "ema": True}


@dataclass
class Parameter:
    """One updating parameter: factor on a group's stiffness (kind "K") or mass ("M")."""
    name: str
    kind: str             # "K" or "M"
    matrix: sp.csr_matrix


@dataclass
class UpdateModel:
    sub: Substructure
    loss_factor: float
    parameters: list[Parameter]
    options: dict
    source: str
    plate: PlateSpec | None = None
    element_centroids: np.ndarray | None = None
    group_elements: dict = field(default_factory=dict)

    def matrices(self, factors) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """K and M with the given parameter factors (1 = unchanged)."""
        K, M = self.sub.K.copy(), self.sub.M.copy()
        for p, f in zip(self.parameters, factors):
            if f != 1.0:
                if p.kind == "K":
                    K = K + (f - 1.0) * p.matrix
                else:
                    M = M + (f - 1.0) * p.matrix
        return K.tocsr(), M.tocsr()


def _toml(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ModelError(path, "file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ModelError(path, f"not valid TOML: {e}") from None


def read_model(path, groups_path=None) -> UpdateModel:
    path = Path(path)
    doc = _toml(path)
    groups = list(doc.get("group", []))
    gsrc = {id(g): (str(path), path.parent) for g in groups}
    if groups_path is not None:
        gp = Path(groups_path)
        gdoc = _toml(gp)
        strict_keys(str(gp), "top level", gdoc, {"group"})
        extra = list(gdoc.get("group", []))
        for g in extra:
            gsrc[id(g)] = (str(gp), gp.parent)
        groups += extra
    return parse_model(doc, str(path), path.parent, groups, gsrc)


def parse_model(doc, src, base: Path, groups=None, gsrc=None) -> UpdateModel:
    strict_keys(src, "top level", doc, TOP_KEYS)
    m = doc.get("model")
    if m is None:
        raise ModelError(src, "no [model] table")
    strict_keys(src, "[model]", m, MODEL_KEYS)
    name = m.get("name", "model")
    eta = m.get("loss_factor", 0.0)
    if isinstance(eta, bool) or not isinstance(eta, (int, float)) or not 0 <= eta < 1:
        raise ModelError(src, f"[model] loss_factor must be a number in [0, 1), got {eta!r}")
    opts = dict(UPDATE_DEFAULTS)
    u = doc.get("update", {})
    strict_keys(src, "[update]", u, UPDATE_KEYS)
    opts.update(u)
    _check_options(src, opts)
    kinds = [k for k in ("plate", "op4", "mass") if k in m]
    if len(kinds) != 1:
        raise ModelError(src, "[model]: give one model: plate = {...}, op4 + bdf, or mass + stiffness")
    spec = None
    if "plate" in m:
        spec, first, sub = _plate(src, name, m["plate"])
    elif "op4" in m:
        if "bdf" not in m:
            raise ModelError(src, "[model]: op4 needs bdf = \"...\"")
        sub = load_op4(name, m["op4"], m["bdf"], m.get("op4_stiffness"), m.get("op4_mass"), base)
    else:
        if "stiffness" not in m:
            raise ModelError(src, "[model]: mass needs stiffness = \"...\"")
        sub = load_mtx(name, m["mass"], m["stiffness"], m.get("dof_map"), m.get("nodes"), base)
    full_n = sub.n
    keep = None
    if "fixed" in m:
        if not isinstance(m["fixed"], list):
            raise ModelError(src, "[model] fixed must be a list of row indices or [node, component]")
        rows = [sub.resolve(r) for r in m["fixed"]]
        keep = np.setdiff1d(np.arange(sub.n), rows)
        sub = sub.restrained(rows)
    groups = doc.get("group", []) if groups is None else groups
    gsrc = gsrc or {}
    if not groups:
        raise ModelError(src, "no [[group]] table: declare the parameter groups to update "
                              "(in the model file or with --groups)")
    params, cents, gel = [], None, {}
    names = set()
    for k, g in enumerate(groups):
        gs, gbase = gsrc.get(id(g), (src, base))
        where = f"[[group]] {k + 1}"
        strict_keys(gs, where, g, GROUP_KEYS)
        gname = g.get("name")
        if not isinstance(gname, str) or not gname:
            raise ModelError(gs, f"{where}: name must be a non-empty string")
        if gname in names:
            raise ModelError(gs, f"{where}: group name {gname!r} used twice")
        names.add(gname)
        where = f"[[group]] {gname!r}"
        which = g.get("parameters", ["stiffness"])
        if not isinstance(which, list) or not which or any(w not in ("stiffness", "mass") for w in which) \
                or len(set(which)) != len(which):
            raise ModelError(gs, f"{where}: parameters must be a list of \"stiffness\" and/or \"mass\", got {which!r}")
        if spec is not None:
            if "stiffness" in g or "mass" in g:
                raise ModelError(gs, f"{where}: a plate model's groups are element sets (elements, region or "
                                     "polygon), not matrix files")
            els, cents = _select_elements(gs, where, g, spec, src)
            gel[gname] = els
            Kg, Mg = plate_group_matrices(spec, first, els, sub, name)
            mats = {"stiffness": Kg, "mass": Mg}
        else:
            if any(key in g for key in ("elements", "region", "polygon")):
                raise ModelError(gs, f"{where}: an imported model's groups are matrix files "
                                     "(stiffness = \"Ki.mtx\", mass = \"Mi.mtx\"), not element sets")
            mats = {}
            for w in which:
                if w not in g:
                    raise ModelError(gs, f"{where}: parameters include {w!r} but no {w} = \"FILE.mtx\" is given")
                A = read_mtx(gbase / g[w])
                if A.shape != (full_n, full_n):
                    raise ModelError(gbase / g[w], f"group {gname!r} {w} matrix is {A.shape[0]}×{A.shape[1]}; "
                                                   f"expected {full_n}×{full_n} like the model's")
                if keep is not None:
                    A = A[keep][:, keep]
                if abs(A - A.T).max() > 1e-9 * max(abs(A).max(), 1e-300):
                    raise ModelError(gbase / g[w], f"group {gname!r} {w} matrix is not symmetric")
                mats[w] = ((A + A.T) * 0.5).tocsr()
        for w in which:
            A = mats[w]
            if A.nnz == 0 or abs(A).max() == 0:
                raise ModelError(gs, f"{where}: its {w} matrix is all zero (the group holds nothing of the model)")
            params.append(Parameter(f"{gname}.{'K' if w == 'stiffness' else 'M'}",
                                    "K" if w == "stiffness" else "M", A))
    return UpdateModel(sub, float(eta), params, opts, src, spec, cents, gel)


def _check_options(src, o):
    def pos_int(k):
        v = o[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ModelError(src, f"[update] {k} must be a positive integer, got {v!r}")
    pos_int("points")
    pos_int("max_iterations")
    for k in ("exclude_widths", "tolerance"):
        v = o[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0 or (k == "tolerance" and v == 0):
            raise ModelError(src, f"[update] {k} must be a {'positive' if k == 'tolerance' else 'non-negative'} "
                                  f"number, got {v!r}")
    if o["regularisation"] not in ("tsvd", "tikhonov"):
        raise ModelError(src, f"[update] regularisation must be \"tsvd\" or \"tikhonov\", got {o['regularisation']!r}")
    if o["rule"] not in ("gcv", "lcurve"):
        raise ModelError(src, f"[update] rule must be \"gcv\" or \"lcurve\", got {o['rule']!r}")
    for k in ("f_min_hz", "f_max_hz"):
        v = o[k]
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0):
            raise ModelError(src, f"[update] {k} must be a non-negative number, got {v!r}")
    if o["modes"] is not None:
        pos_int("modes")
    for k in ("residual", "ema"):
        if not isinstance(o[k], bool):
            raise ModelError(src, f"[update] {k} must be true or false, got {o[k]!r}")


def _plate(src, name, p):
    where = "[model] plate"
    strict_keys(src, where, p, PLATE_KEYS)
    missing = [k for k in ("vertices", "thickness", "E", "nu", "rho") if k not in p]
    if missing:
        raise ModelError(src, f"{where}: missing {missing[0]!r}")
    first = int(p.get("first_node_id", 1))
    spec = PlateSpec(p["vertices"], float(p["thickness"]), float(p["E"]), float(p["nu"]), float(p["rho"]),
                     tuple(p.get("divisions", (8, 8))), p.get("element", "quad"), p.get("size"),
                     p.get("clamp", []))
    return spec, first, build_plate(spec, name, first)


def _select_elements(gs, where, g, spec, src):
    xy, elems = mesh_outline(spec, src)
    cents = xy[elems].mean(axis=1)
    given = [k for k in ("elements", "region", "polygon") if k in g]
    if len(given) != 1:
        raise ModelError(gs, f"{where}: give one of elements = [...], region = [[x0, y0], [x1, y1]] "
                             "or polygon = [[x, y], ...]")
    if "elements" in g:
        e = g["elements"]
        if not isinstance(e, list) or not e or not all(isinstance(v, int) and not isinstance(v, bool) for v in e):
            raise ModelError(gs, f"{where}: elements must be a list of 0-based element numbers")
        bad = [v for v in e if not 0 <= v < len(elems)]
        if bad:
            raise ModelError(gs, f"{where}: element {bad[0]} out of range 0..{len(elems) - 1}")
        sel = np.unique(e)
    elif "region" in g:
        r = np.asarray(g["region"], dtype=float) if _numeric(g["region"]) else None
        if r is None or r.shape != (2, 2):
            raise ModelError(gs, f"{where}: region must be [[x_min, y_min], [x_max, y_max]], got {g['region']!r}")
        lo, hi = r.min(0), r.max(0)
        sel = np.flatnonzero(np.all((cents >= lo) & (cents <= hi), axis=1))
    else:
        from matplotlib.path import Path as MplPath
        P = np.asarray(g["polygon"], dtype=float) if _numeric(g["polygon"]) else None
        if P is None or P.ndim != 2 or P.shape[1] != 2 or len(P) < 3:
            raise ModelError(gs, f"{where}: polygon must be 3 or more [x, y] pairs")
        sel = np.flatnonzero(MplPath(P).contains_points(cents))
    if sel.size == 0:
        raise ModelError(gs, f"{where}: selects no element of the mesh ({len(elems)} elements)")
    return sel, cents


def _numeric(v):
    try:
        np.asarray(v, dtype=float)
        return True
    except (TypeError, ValueError):
        return False


def plate_group_matrices(spec: PlateSpec, first, els, sub: Substructure, name):
    """The stiffness and mass of the elements ``els`` alone, in the rows of ``sub``.

    Same pyfe3d elements and properties as structure.plate.build_plate, so the
    groups of a partition of the mesh add up to the model's K and M.
    """
    from pyfe3d import DOF

    from ..structure.plate import element_matrices
    if sub.dof_map is None:
        raise ModelError(name, "a plate group needs the model's DOF map")
    xy, elems = mesh_outline(spec, name)
    K, M = element_matrices(xy, [elems[i] for i in els], spec, name)
    # rows of the substructure (after clamping) in pyfe3d's numbering
    rows = (sub.dof_map[:, 0] - first) * DOF + (sub.dof_map[:, 1] - 1)
    assert set(np.unique(sub.dof_map[:, 1])) <= set(KEPT)
    Kg, Mg = K[rows][:, rows], M[rows][:, rows]
    return ((Kg + Kg.T) * 0.5).tocsr(), ((Mg + Mg.T) * 0.5).tocsr()
