"""Built-in flat plate meshes with element matrices from pyfe3d.

Element matrices come from pyfe3d's Quad4 / Tria3R shells (FSDT, consistent
mass) rather than hand-written plate elements. The plate lies in the z = 0
plane with no offset, so the membrane DOF (u, v) and the drilling rotation
θz do not couple to bending: the bending block (w, θx, θy: components 3, 4,
5) is taken exactly as it is and u, v, θz are left out of the model, which
is the same as restraining them. Each kept node has the paper's three DOF.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .errors import ModelError
from .model import Substructure

#: components kept per node (NASTRAN numbering): w, θx, θy
KEPT = (3, 4, 5)
#: element names of the plate spec → pyfe3d classes
ELEMENTS = {"quad": "Quad4", "quad4r": "Quad4R", "tria": "Tria3DSG", "tria3r": "Tria3R"}
NOTE = "plate bending DOF w, θx, θy kept; in-plane u, v and drilling θz left out (decoupled for a flat plate)"


@dataclass
class PlateSpec:
    """A flat plate: outline, material, mesh and clamped edges.

    ``vertices``: the outline, counter-clockwise (x, y) in m. A 4-vertex
    outline (rectangle, trapezoid, any convex quadrilateral) gets a mapped
    mesh of ``divisions = (n12, n23)`` cells along edges 1–2 and 2–3; more
    vertices get a triangle mesh of about ``size`` m. ``element``: "quad" or
    "tria" (a mapped quad cell split in two). ``clamp``: segments
    [[x1, y1], [x2, y2]] whose nodes are fixed in all DOF.
    """

    vertices: list
    thickness: float
    E: float
    nu: float
    rho: float
    divisions: tuple = (8, 8)
    element: str = "quad"
    size: float | None = None
    clamp: list = field(default_factory=list)


def mesh_outline(spec: PlateSpec, source="plate"):
    """Node coordinates (m, 2) and element connectivity (0-based)."""
    V = np.asarray(spec.vertices, dtype=float)
    if V.ndim != 2 or V.shape[1] != 2 or len(V) < 3:
        raise ModelError(source, f"vertices must be 3 or more [x, y] pairs, got {spec.vertices!r}")
    area2 = np.sum(V[:, 0] * np.roll(V[:, 1], -1) - np.roll(V[:, 0], -1) * V[:, 1])
    if area2 <= 0:
        raise ModelError(source, "vertices must go counter-clockwise and enclose an area")
    if spec.element not in ELEMENTS:
        raise ModelError(source, f"element {spec.element!r} is not one of {', '.join(ELEMENTS)}")
    if len(V) == 4:
        return _mapped(V, spec, source)
    if spec.element.startswith("quad"):
        raise ModelError(source, f"a {len(V)}-vertex outline is meshed with triangles: set element = 'tria'")
    return _triangulated(V, spec, source)


def _mapped(V, spec, source):
    n1, n2 = (int(d) for d in spec.divisions)
    if n1 < 1 or n2 < 1:
        raise ModelError(source, f"divisions must be two positive integers, got {spec.divisions!r}")
    s = np.linspace(0, 1, n1 + 1)
    t = np.linspace(0, 1, n2 + 1)
    S, T = np.meshgrid(s, t)                       # row j along edge 2–3
    S, T = S.ravel(), T.ravel()
    xy = ((1 - S) * (1 - T))[:, None] * V[0] + (S * (1 - T))[:, None] * V[1] \
        + (S * T)[:, None] * V[2] + ((1 - S) * T)[:, None] * V[3]
    idx = np.arange((n1 + 1) * (n2 + 1)).reshape(n2 + 1, n1 + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    if spec.element.startswith("quad"):
        elems = np.column_stack([a, b, c, d])
    else:
        elems = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return xy, elems


def _triangulated(V, spec, source):
    from matplotlib.path import Path as MplPath
    from scipy.spatial import Delaunay
    if not spec.size or spec.size <= 0:
        raise ModelError(source, "a polygon of more than 4 vertices needs size = element size in m")
    h = float(spec.size)
    pts = []
    for p, q in zip(V, np.roll(V, -1, axis=0)):
        n = max(1, int(np.ceil(np.linalg.norm(q - p) / h)))
        pts.append(p + (q - p) * np.arange(n)[:, None] / n)
    boundary = np.vstack(pts)
    lo, hi = V.min(0), V.max(0)
    gx, gy = np.meshgrid(np.arange(lo[0] + h / 2, hi[0], h), np.arange(lo[1] + h / 2, hi[1], h * np.sqrt(3) / 2))
    gx = gx + (np.arange(gx.shape[0])[:, None] % 2) * h / 2     # staggered rows: near-equilateral cells
    inner = np.column_stack([gx.ravel(), gy.ravel()])
    path = MplPath(V)
    inner = inner[path.contains_points(inner, radius=-0.3 * h)]
    d = np.min(np.linalg.norm(inner[:, None, :] - boundary[None], axis=2), axis=1) if len(inner) else []
    inner = inner[np.asarray(d) > 0.5 * h] if len(inner) else inner
    xy = np.vstack([boundary, inner])
    tri = Delaunay(xy).simplices
    cent = xy[tri].mean(axis=1)
    tri = tri[path.contains_points(cent)]
    # counter-clockwise connectivity so every element normal is +z
    e1, e2 = xy[tri[:, 1]] - xy[tri[:, 0]], xy[tri[:, 2]] - xy[tri[:, 0]]
    flip = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return xy, tri


def _on_segment(xy, seg, tol):
    p, q = np.asarray(seg, dtype=float)
    d = q - p
    L2 = float(d @ d)
    t = np.clip(((xy - p) @ d) / L2, 0, 1) if L2 > 0 else np.zeros(len(xy))
    return np.linalg.norm(xy - (p + t[:, None] * d), axis=1) <= tol


def nodes_on(sub_coords: np.ndarray, node_ids: np.ndarray, seg, tol=None) -> np.ndarray:
    """Node ids on a segment [[x1, y1], [x2, y2]], ordered along it."""
    xy = sub_coords[:, :2]
    if tol is None:
        tol = 1e-6 * float(np.ptp(xy, axis=0).max())
    on = _on_segment(xy, seg, tol)
    p = np.asarray(seg[0], dtype=float)
    order = np.argsort(np.linalg.norm(xy[on] - p, axis=1))
    return node_ids[on][order]


def build_plate(spec: PlateSpec, name="plate", first_node_id=1) -> Substructure:
    """Assemble the plate's sparse K and M with pyfe3d, keep w, θx, θy, clamp edges."""
    for key in ("thickness", "E", "rho"):
        if not getattr(spec, key) > 0:
            raise ModelError(name, f"plate {key} must be > 0, got {getattr(spec, key)!r}")
    if not -1 < spec.nu < 0.5:
        raise ModelError(name, f"plate nu must be in (-1, 0.5), got {spec.nu!r}")
    xy, elems = mesh_outline(spec, name)
    return assemble_mesh(xy, elems, spec, name, first_node_id)


def element_matrices(xy, elems, spec: PlateSpec, name="plate", tria_element="tria"):
    """K, M (csr, pyfe3d's 6 DOF per node, all nodes of ``xy``) of the
    elements ``elems`` (0-based connectivity, 4 nodes: ``spec.element``'s
    quad, or "quad" for a triangle spec; 3 nodes: ``tria_element``), so one
    mesh may mix them and a subset of elements gives that group's share."""
    import pyfe3d
    from pyfe3d import DOF, INT
    from pyfe3d.shellprop_utils import isotropic_plate

    xy = np.asarray(xy, dtype=float)
    nn = len(xy)
    x3 = np.zeros(3 * nn)
    x3[0::3], x3[1::3] = xy[:, 0], xy[:, 1]
    prop = isotropic_plate(thickness=spec.thickness, E=spec.E, nu=spec.nu, rho=spec.rho)
    quad = spec.element if spec.element.startswith("quad") else "quad"
    tria = spec.element if not spec.element.startswith("quad") else tria_element
    kinds = {4: ELEMENTS[quad], 3: ELEMENTS[tria]}
    groups: dict[int, list] = {}
    for en in elems:
        if len(en) not in kinds:
            raise ModelError(name, f"element {list(en)!r} has {len(en)} nodes; expected 3 or 4")
        groups.setdefault(len(en), []).append(en)
    parts = []
    for size, group in groups.items():
        cls = kinds[size]
        data = getattr(pyfe3d, cls + "Data")()
        probe = getattr(pyfe3d, cls + "Probe")()
        Elem = getattr(pyfe3d, cls)
        ne = len(group)
        Kr = np.zeros(data.KC0_SPARSE_SIZE * ne, dtype=INT)
        Kc = np.zeros_like(Kr)
        Kv = np.zeros(data.KC0_SPARSE_SIZE * ne)
        Mr = np.zeros(data.M_SPARSE_SIZE * ne, dtype=INT)
        Mc = np.zeros_like(Mr)
        Mv = np.zeros(data.M_SPARSE_SIZE * ne)
        for k, en in enumerate(group):
            el = Elem(probe)
            for j, n in enumerate(en, start=1):
                setattr(el, f"n{j}", int(n))
                setattr(el, f"c{j}", DOF * int(n))
            el.init_k_KC0 = k * data.KC0_SPARSE_SIZE
            el.init_k_M = k * data.M_SPARSE_SIZE
            el.update_rotation_matrix(x3)
            el.update_probe_xe(x3)
            el.update_KC0(Kr, Kc, Kv, prop)
            el.update_M(Mr, Mc, Mv, prop)
        parts.append((Kr, Kc, Kv, Mr, Mc, Mv))
    if len(parts) == 1:
        Kr, Kc, Kv, Mr, Mc, Mv = parts[0]
    else:
        Kr, Kc, Kv, Mr, Mc, Mv = (np.concatenate([p[i] for p in parts]) for i in range(6))
    del parts
    N = DOF * nn
    K = sp.coo_matrix((Kv, (Kr, Kc)), shape=(N, N)).tocsr()
    del Kr, Kc, Kv                      # the element arrays are the memory peak of a big mesh
    M = sp.coo_matrix((Mv, (Mr, Mc)), shape=(N, N)).tocsr()
    return K, M


def assemble_mesh(xy, elems, spec: PlateSpec, name="plate", first_node_id=1,
                  tria_element="tria") -> Substructure:
    """K, M of a given mesh: ``xy`` (m, 2) and 0-based connectivity, each
    element 4 nodes (``spec.element``'s quad, or "quad" for a triangle
    spec) or 3 nodes (``tria_element``), so one mesh may mix them."""
    from pyfe3d import DOF

    xy = np.asarray(xy, dtype=float)
    nn = len(xy)
    K, M = element_matrices(xy, elems, spec, name, tria_element)
    N = DOF * nn
    bend = np.concatenate([DOF * np.arange(nn) + (c - 1) for c in KEPT])
    bend.sort()
    # the left-out block must not couple to bending, or leaving it out would change the model
    is_bend = np.zeros(N, bool)
    is_bend[bend] = True
    Kb = K[bend]
    cpl = abs(Kb[:, ~is_bend]).max() if (~is_bend).any() else 0.0
    if cpl > 1e-9 * abs(K.data).max():
        raise ModelError(name, f"plate membrane–bending coupling {cpl:.3g} is not negligible")
    K = Kb[:, bend].tocsr()
    del Kb
    M = M[bend][:, bend].tocsr()
    node_ids = np.arange(first_node_id, first_node_id + nn)
    dof_map = np.column_stack([node_ids[bend // DOF], bend % DOF + 1])
    coords = np.column_stack([xy, np.zeros(nn)])
    sub = Substructure(name, K, M, dof_map, node_ids, coords, [tuple(node_ids[np.asarray(e)]) for e in elems], NOTE)
    fixed_nodes: set[int] = set()
    for seg in spec.clamp:
        if np.asarray(seg, dtype=float).shape != (2, 2):
            raise ModelError(name, f"clamp segment {seg!r} is not [[x1, y1], [x2, y2]]")
        on = nodes_on(coords, node_ids, seg)
        if on.size == 0:
            raise ModelError(name, f"clamp segment {seg!r} holds no node of the mesh")
        fixed_nodes.update(int(v) for v in on)
    if fixed_nodes:
        rows = np.flatnonzero(np.isin(dof_map[:, 0], list(fixed_nodes)))
        sub = sub.restrained(rows)
        sub.note = NOTE + f"; {len(fixed_nodes)} clamped nodes removed"
    return sub


def plate_lambda(omega, a, spec: PlateSpec):
    """Frequency parameter λ = ω a² √(ρh/D) of a square plate of side a."""
    D = spec.E * spec.thickness ** 3 / (12 * (1 - spec.nu ** 2))
    return np.asarray(omega) * a ** 2 * np.sqrt(spec.rho * spec.thickness / D)
