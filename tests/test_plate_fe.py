"""Plate elements (pyfe3d Quad4 / Tria3DSG) against known square-plate values."""

import numpy as np
import pytest
from scipy.sparse.linalg import eigsh

from identify.structure.errors import ModelError
from identify.structure.plate import PlateSpec, build_plate, plate_lambda

# converged cantilever (CFFF) values, ν = 0.3 (the Ritz tables are 0.2–0.7 % high)
CFFF = np.array([3.471, 8.506, 21.28, 27.20, 30.96, 54.19])
A, H = 1.0, 0.001        # a/h = 1000: thin, so the Kirchhoff reference applies


def _spec(n, element="quad", clamp=True):
    return PlateSpec(vertices=[[0, 0], [A, 0], [A, A], [0, A]], thickness=H, E=70e9, nu=0.3, rho=2700,
                     divisions=(n, n), element=element, clamp=[[[0, 0], [0, A]]] if clamp else [])


def _lam(spec, k, sigma):
    sub = build_plate(spec)
    w2 = np.sort(eigsh(sub.K, k=k, M=sub.M, sigma=sigma, which="LM")[0])
    return plate_lambda(np.sqrt(np.abs(w2)), A, spec), sub


def test_cantilever_square_plate_within_1_percent_and_converging():
    errs = {}
    for n in (8, 16, 32):
        lam, sub = _lam(_spec(n), 6, 0.0)
        errs[n] = np.abs(lam / CFFF - 1)
    assert np.all(errs[16] < 0.01), errs[16]
    assert np.all(errs[32] < errs[16]) and np.all(errs[16] < errs[8])


def test_plate_keeps_w_thetax_thetay_only():
    sub = build_plate(_spec(4))
    assert set(np.unique(sub.dof_map[:, 1])) == {3, 4, 5}
    assert sub.n == 3 * 4 * 5                 # 5 clamped of 25 nodes
    assert "u, v and drilling θz left out" in sub.note


def test_free_free_square_plate_three_rigid_modes_and_lambda4():
    spec = _spec(16, element="tria", clamp=False)
    lam, _ = _lam(spec, 5, -1.0)
    assert np.all(lam[:3] < 1e-3 * lam[3])
    assert lam[3] > 1e-1
    assert abs(lam[3] / 13.47 - 1) < 0.01, lam[3]


def test_trapezoid_and_polygon_meshes():
    trap = PlateSpec(vertices=[[0, 0], [0.3, 0], [0.25, 0.2], [0.05, 0.2]], thickness=0.002, E=72e9, nu=0.33,
                     rho=2800, divisions=(6, 4), element="tria", clamp=[[[0, 0], [0.3, 0]]])
    sub = build_plate(trap)
    assert len(sub.elements) == 2 * 6 * 4
    hexagon = [[np.cos(t) * 0.1, np.sin(t) * 0.1] for t in np.linspace(0, 2 * np.pi, 7)[:-1]]
    poly = PlateSpec(vertices=hexagon, thickness=0.002, E=72e9, nu=0.33, rho=2800, element="tria", size=0.02)
    sub = build_plate(poly)
    # the triangles cover the hexagon's area exactly
    xy = {int(n): sub.coords[i, :2] for i, n in enumerate(sub.node_ids)}
    def cross(u, v):
        return u[0] * v[1] - u[1] * v[0]
    area = sum(abs(cross(xy[b] - xy[a], xy[c] - xy[a])) / 2 for a, b, c in sub.elements)
    assert area == pytest.approx(3 * np.sqrt(3) / 2 * 0.1 ** 2, rel=1e-9)
    # free hexagon: three rigid-body modes, then elastic
    w2 = np.sort(eigsh(sub.K, k=4, M=sub.M, sigma=-1.0, which="LM")[0])
    assert np.all(np.abs(w2[:3]) < 1e-6 * w2[3])


@pytest.mark.parametrize("bad, msg", [
    (dict(vertices=[[0, 0], [0, 1], [1, 1], [1, 0]]), "counter-clockwise"),
    (dict(element="hex"), "element"),
    (dict(thickness=-1.0), "thickness"),
    (dict(clamp=[[[5, 5], [6, 6]]]), "no node"),
])
def test_bad_plate_input(bad, msg):
    kw = dict(vertices=[[0, 0], [1, 0], [1, 1], [0, 1]], thickness=0.01, E=70e9, nu=0.3, rho=2700)
    kw.update(bad)
    with pytest.raises(ModelError, match=msg):
        build_plate(PlateSpec(**kw))
