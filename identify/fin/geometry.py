"""Meshes of the fin's two substructures, approximating Fig. 7.

The paper gives the element types and DOF counts (A: Tria3 + Quad4, 105 DOF;
B: Quad4, 99 DOF; w, θx, θy per node) but not dimensions we can read, so ours
are chosen for two targets of the paper, with the hinge of Table 1:

- the upper wing B about the hinge line has the inertia that puts the in-gap
  rigid rotation √(K2/J) near Table 4's 61.4 Hz (J = ρ t c b³/3 ≈ 4.1e-4 kg·m²);
- B's first bending mode clamped at the hinge is above 1 kHz, like the
  paper's second free-free mode (1265 Hz measured).

x runs along the hinge line (chord), y spanwise; the hinge line is y = 0.

- A, lower wing: 12 mm aluminium, chord 0.14 m, span 0.08 m (y = −0.08..0),
  10 × 2 Quad4 cells, plus a swept leading-edge fillet of 3 Tria3 out to
  x = −0.06 m at the root: 35 nodes, 105 DOF; the root y = −0.08 is the
  clamped edge. Its span and thickness set the free–free hinge mode
  (Table 3: A's rotary inertia against B's) while keeping it stiff.
- B, upper wing: 8 mm aluminium, chord 0.14 m, span 0.073 m (y = 0..0.073),
  10 × 2 Quad4 cells: 33 nodes, 99 DOF.
- The hinge line holds 11 nodes of each mesh (33 interface DOF each).

99 = 3 × 11 nodes forces 11 nodes along one edge of B; the bending target
forces a short span, so the 11 are along the hinge line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..structure.model import Substructure
from ..structure.plate import PlateSpec, assemble_mesh


@dataclass(frozen=True)
class FinGeometry:
    chord: float = 0.14          # m, along the hinge line
    span_a: float = 0.08         # m, lower wing, root to hinge
    span_b: float = 0.073        # m, upper wing, hinge to tip
    fillet: float = 0.06         # m, leading-edge sweep of A's root
    thick_a: float = 0.012
    thick_b: float = 0.008
    E: float = 72.0e9
    nu: float = 0.33
    rho: float = 2800.0
    n_chord: int = 10            # cells along the hinge line
    n_span: int = 2              # cell rows in each wing


FIRST_NODE_A = 1
FIRST_NODE_B = 1001


def _grid(x0, x1, y0, y1, nx, ny):
    X, Y = np.meshgrid(np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1))
    xy = np.column_stack([X.ravel(), Y.ravel()])
    idx = np.arange(xy.shape[0]).reshape(ny + 1, nx + 1)
    quads = np.column_stack([idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(),
                             idx[1:, 1:].ravel(), idx[1:, :-1].ravel()])
    return xy, idx, [tuple(q) for q in quads]


def _ccw(xy, tri):
    a, b, c = (xy[i] for i in tri)
    e1, e2 = b - a, c - a
    return tri if e1[0] * e2[1] - e1[1] * e2[0] > 0 else (tri[0], tri[2], tri[1])


def mesh_a(g: FinGeometry):
    """Nodes, elements (quads and triangles), root nodes and hinge nodes of A."""
    xy, idx, quads = _grid(0.0, g.chord, -g.span_a, 0.0, g.n_chord, g.n_span)
    n = len(xy)
    # fillet nodes on the swept leading edge, one per cell row below the hinge row
    fy = np.linspace(-g.span_a, 0.0, g.n_span + 1)[:-1]
    fx = -g.fillet * (0.0 - fy) / g.span_a
    f_ids = n + np.arange(fy.size)
    xy = np.vstack([xy, np.column_stack([fx, fy])])
    edge = idx[:, 0]                            # x = 0 column, root to hinge
    tris = []
    for j in range(g.n_span):
        tris.append(_ccw(xy, (f_ids[j], edge[j], edge[j + 1])))
        upper = f_ids[j + 1] if j + 1 < fy.size else None
        if upper is not None:
            tris.append(_ccw(xy, (f_ids[j], edge[j + 1], upper)))
    root = np.concatenate([idx[0], [f_ids[0]]])
    return xy, quads + tris, root, idx[-1]


def mesh_b(g: FinGeometry):
    xy, idx, quads = _grid(0.0, g.chord, 0.0, g.span_b, g.n_chord, g.n_span)
    return xy, quads, idx[0], idx[-1]


def _spec(g, t):
    return PlateSpec(vertices=[[0, 0], [1, 0], [1, 1], [0, 1]], thickness=t, E=g.E, nu=g.nu, rho=g.rho)


@dataclass
class FinMeshes:
    A: Substructure
    B: Substructure
    hinge_a: np.ndarray          # node ids of A on the hinge line, along x
    hinge_b: np.ndarray
    root_a: np.ndarray           # node ids of A's clamped root
    tip_b: np.ndarray            # node ids of B's tip edge, along x
    geometry: FinGeometry


def build_fin(g: FinGeometry = FinGeometry()) -> FinMeshes:
    """Both substructures, free (A's root is clamped by the model, not here)."""
    xa, ea, root, hinge = mesh_a(g)
    xb, eb, hinge_b, tip = mesh_b(g)
    A = assemble_mesh(xa, ea, _spec(g, g.thick_a), "A", FIRST_NODE_A)
    B = assemble_mesh(xb, eb, _spec(g, g.thick_b), "B", FIRST_NODE_B)
    A.note += "; lower wing: Quad4 + Tria3 (fin geometry, identify/fin/geometry.py)"
    B.note += "; upper wing: Quad4 (fin geometry, identify/fin/geometry.py)"
    return FinMeshes(A, B, hinge + FIRST_NODE_A, hinge_b + FIRST_NODE_B, root + FIRST_NODE_A,
                     tip + FIRST_NODE_B, g)


def describe(g: FinGeometry = FinGeometry()) -> dict:
    m = build_fin(g)
    assert m.A.node_ids is not None and m.B.node_ids is not None  # plate meshes have node tables
    return {"A": {"dof": m.A.n, "nodes": len(m.A.node_ids), "quads": sum(len(e) == 4 for e in m.A.elements),
                  "trias": sum(len(e) == 3 for e in m.A.elements)},
            "B": {"dof": m.B.n, "nodes": len(m.B.node_ids), "quads": sum(len(e) == 4 for e in m.B.elements)},
            "geometry": g.__dict__.copy()}
