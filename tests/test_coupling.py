"""Coupling (Eqs. 12–26): the paper's Table 2 pattern, limits, several
substructures, joint springs, and errors."""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from identify.structure.assembly_file import parse_assembly
from identify.structure.coupling import Assembly, Part, Spring, full_model, synthesize
from identify.structure.errors import ModelError
from identify.structure.plate_example import example_toml
from identify.structure.synthesis import run


def _example(ma=3, mb=7, k=3.0):
    asm, _ = parse_assembly(tomllib.loads(example_toml(ma, mb, k)), "example", Path("."))
    return asm


def test_table2_pattern_with_3_and_7_modes():
    js = run(_example(), 10, compare_full=True)["json"]
    f, full, err, mac = (np.array(js[k]) for k in ("frequencies_hz", "full_model_hz", "error_percent", "mac"))
    assert 19 < full[0] < 26                                    # near the paper's 22.6 Hz
    assert np.all(np.abs(err[:9]) < 0.5), err
    assert np.all(mac[:9] >= 0.995), mac
    assert err[9] > 5 * np.abs(err[:9]).max() and mac[9] < 0.95   # mode 10 visibly worse
    assert np.all(f[:10] >= full[:10] * (1 - 1e-9))             # Rayleigh–Ritz bound


def test_table2_with_enough_modes_all_ten_within_0_05_percent():
    js = run(_example(15, 15), 10, compare_full=True)["json"]
    assert np.all(np.abs(js["error_percent"][:10]) < 0.05), js["error_percent"]
    assert np.all(np.array(js["mac"][:10]) > 0.999)


def test_stiff_hinge_springs_equal_rigid_coupling():
    doc = tomllib.loads(example_toml())
    for s in doc.pop("spring"):                                 # the same DOF tied rigidly instead
        doc["connection"].append({"a": s["a"], "b": s["b"]})
    rigid = synthesize(parse_assembly(doc, "rigid", Path("."))[0]).frequencies_hz()[:10]
    f = {k: synthesize(_example(k=k)).frequencies_hz()[:10] for k in (1e4, 1e5, 1e6)}
    # a penalty spring converges as 1/k; from ~1e6 N·m/rad on floating point costs about
    # as much as the penalty gains, so the limit K_θ → ∞ is taken by Richardson extrapolation
    limit = (1e5 * f[1e5] - 1e4 * f[1e4]) / (1e5 - 1e4)
    assert np.allclose(limit, rigid, rtol=1e-6, atol=0)
    assert np.allclose(f[1e6], rigid, rtol=1e-5, atol=0)
    err = [np.abs(f[k] / rigid - 1).max() for k in (1e4, 1e5)]
    assert 5 < err[0] / err[1] < 20                              # the 1/k convergence itself
    assert not np.allclose(synthesize(_example(k=3.0)).frequencies_hz()[:10], rigid, rtol=1e-2)


def _beam_plates(n_sub, free=True, clamp_first=False):
    """n_sub square plates in a row, neighbours tied along their shared edge."""
    doc = {"assembly": {"free": free}, "substructure": {}, "connection": []}
    nid = {}
    for s in range(n_sub):
        x0 = 0.1 * s
        plate = {"vertices": [[x0, 0], [x0 + 0.1, 0], [x0 + 0.1, 0.1], [x0, 0.1]], "thickness": 0.002,
                 "E": 72e9, "nu": 0.33, "rho": 2800.0, "divisions": [4, 4], "element": "tria",
                 "first_node_id": 1000 * s + 1}
        if clamp_first and s == 0:
            plate["clamp"] = [[[0, 0], [0, 0.1]]]
        left = [1000 * s + 1 + 5 * j for j in range(5)]
        right = [1000 * s + 5 + 5 * j for j in range(5)]
        iface = ([] if s == 0 else left) + ([] if s == n_sub - 1 else right)
        doc["substructure"][f"P{s}"] = {"plate": plate, "modes": 12,
                                        "interface": [[n, c] for n in iface for c in (3, 4, 5)]}
        nid[s] = (left, right)
    for s in range(n_sub - 1):
        for a, b in zip(nid[s][1], nid[s + 1][0]):
            for c in (3, 4, 5):
                doc["connection"].append({"a": [f"P{s}", [a, c]], "b": [f"P{s + 1}", [b, c]]})
    return doc


def test_three_free_free_substructures_give_three_rigid_modes_and_match_full():
    asm, _ = parse_assembly(_beam_plates(3), "chain", Path("."))
    res = run(asm, 9, compare_full=True)
    js = res["json"]
    assert js["rigid_body_modes"] == 3
    full = np.array(js["full_model_hz"])
    assert np.all(full[:3] == 0) and full[3] > 1
    assert np.allclose(js["frequencies_hz"][3:9], full[3:9], rtol=2e-2)
    assert np.all(np.array(js["mac"][3:9]) > 0.99)


def test_unrestrained_assembly_asked_for_fixed_base_results_is_an_error():
    asm, _ = parse_assembly(_beam_plates(2, free=False), "chain.toml", Path("."))
    with pytest.raises(ModelError, match=r"chain.toml.*unrestrained.*3 rigid-body"):
        synthesize(asm)
    asm, _ = parse_assembly(_beam_plates(2, free=False, clamp_first=True), "chain.toml", Path("."))
    assert synthesize(asm).n_rigid == 0


def test_joint_stiffness_matrix_equals_the_same_springs_one_by_one():
    base = _example()
    pairs = [(s.a[0], s.b[0]) for s in base.springs]
    # one 4×4 diagonal joint spring on the four hinge rotations...
    joint = Assembly(base.parts, base.connections,
                     [Spring([p[0] for p in pairs], [p[1] for p in pairs], 3.0 * np.eye(4))], source="joint")
    f_joint = synthesize(joint).frequencies_hz()[:10]
    assert np.allclose(f_joint, synthesize(base).frequencies_hz()[:10], rtol=1e-12)
    # ...and a coupled (non-diagonal) joint matrix acts in the full model the same way
    kj = 3.0 * np.eye(4) + 1.0 * (np.ones((4, 4)) - np.eye(4)) * 0.5
    joint.springs = [Spring([p[0] for p in pairs], [p[1] for p in pairs], kj)]
    K, M, g, off = full_model(joint)
    import scipy.linalg as la
    full = np.sqrt(la.eigh(K.toarray(), M.toarray(), eigvals_only=True)[:5]) / 2 / np.pi
    joint.parts = {k: Part(p.sub, p.interface, 30) for k, p in base.parts.items()}
    assert np.allclose(synthesize(joint).frequencies_hz()[:5], full, rtol=1e-4)


@pytest.mark.parametrize("edit, msg", [
    (lambda d: d["spring"][0].update(k=-3.0), "negative spring stiffness"),
    (lambda d: d["connection"][0].update(a=["C", [21, 3]]), "'C', which is not defined"),
    (lambda d: d["substructure"]["A"].update(modez=3), "unknown key 'modez'"),
    (lambda d: d["substructure"]["A"]["plate"].update(thicknes=3), "unknown key 'thicknes'"),
    (lambda d: d.update(extra={}), "unknown key 'extra'"),
    (lambda d: d["spring"][0].update(kind="linear"), "linear spring.*rotation"),
    (lambda d: d["substructure"]["A"]["interface"].append([999, 3]), "no DOF \\(node 999"),
    (lambda d: d["substructure"]["A"]["interface"].append([21, 3]), "listed twice"),
    (lambda d: d["connection"][0].update(a=["A", [1, 3]]), "clamped|no DOF|not in that substructure"),
])
def test_bad_assembly_input(edit, msg):
    doc = tomllib.loads(example_toml())
    edit(doc)
    with pytest.raises(ModelError, match=msg):
        synthesize(parse_assembly(doc, "bad.toml", Path("."))[0])
