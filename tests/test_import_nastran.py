"""The same plate as MatrixMarket and as OP4 + BDF (written by pyNastran's
writers, fixtures/make_nastran.py) gives the same result."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from identify.structure.coupling import Assembly, Part, synthesize
from identify.structure.craig_bampton import reduce
from identify.structure.errors import ModelError
from identify.structure.importers import load_mtx, load_op4, read_bdf_numbering, read_op4

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "structure"
TIP = [[n, c] for n in (105, 110, 115, 120) for c in (3, 4, 5)]


def _both():
    a = load_mtx("mtx", "plate_M.mtx", "plate_K.mtx", "plate_dofs.txt", "plate_nodes.txt", FIX)
    b = load_op4("op4", "plate.op4", "plate.bdf", base=FIX)
    return a, b


def test_op4_bdf_and_matrixmarket_are_the_same_substructure():
    a, b = _both()
    assert np.array_equal(a.dof_map, b.dof_map)
    assert abs(a.K - b.K).max() <= 1e-12 * abs(a.K).max()
    assert abs(a.M - b.M).max() <= 1e-12 * abs(a.M).max()
    assert np.allclose(a.coords, b.coords, atol=1e-6)       # the BDF keeps 8-character fields
    ra, rb = reduce(a, TIP, modes=6), reduce(b, TIP, modes=6)
    assert np.allclose(ra.omega2, rb.omega2, rtol=1e-10)
    fa = synthesize(Assembly({"P": Part(a, TIP, 6)})).frequencies_hz()
    fb = synthesize(Assembly({"P": Part(b, TIP, 6)})).frequencies_hz()
    assert np.allclose(fa, fb, rtol=1e-10)
    assert 10 < fa[0] < 100                                  # a 0.2 m aluminium cantilever, 2 mm


def test_our_op4_reader_agrees_with_pynastrans_reader():
    op4 = pytest.importorskip("pyNastran.op4.op4")           # optional: pyNastran pins numpy<2
    theirs = op4.read_op4(str(FIX / "plate.op4"))
    ours = read_op4(FIX / "plate.op4")
    for name in ("KAAX", "MAAX"):
        t = theirs[name].data
        t = t.toarray() if hasattr(t, "toarray") else np.asarray(t)
        t = np.triu(t) + np.triu(t, 1).T if np.allclose(np.tril(t, -1), 0) else t
        assert np.allclose(ours[name].toarray(), t, rtol=0, atol=1e-14 * abs(t).max())


def test_dof_map_follows_grid_ids_and_permanent_constraints():
    ids, xyz, dm = read_bdf_numbering(FIX / "plate.bdf")
    assert ids.tolist() == list(range(101, 121))
    assert dm.shape == (48, 2)                               # 16 free grids × (w, θx, θy)
    assert set(dm[:, 1]) == {3, 4, 5} and 101 not in dm[:, 0]


def test_aset_selects_and_orders_rows(tmp_path):
    (tmp_path / "a.bdf").write_text("BEGIN BULK\nGRID,1,,0.,0.,0.\nGRID,2,,1.,0.,0.\n"
                                    "ASET1,35,2,1\nENDDATA\n")
    ids, xyz, dm = read_bdf_numbering(tmp_path / "a.bdf")
    assert dm.tolist() == [[1, 3], [1, 5], [2, 3], [2, 5]]


def test_nastran_bad_input(tmp_path):
    shutil.copy(FIX / "plate.op4", tmp_path / "plate.op4")
    (tmp_path / "short.bdf").write_text("GRID,101,,0.,0.,0.,,126\n")
    with pytest.raises(ModelError, match="short.bdf: the bulk data numbers 3 DOF but the OP4 matrices are 48"):
        load_op4("P", "plate.op4", "short.bdf", base=tmp_path)
    (tmp_path / "bin.op4").write_bytes(b"\x00\x01\xff\xfe" * 10)
    with pytest.raises(ModelError, match="binary OP4"):
        read_op4(tmp_path / "bin.op4")
    with pytest.raises(ModelError, match="no matrix 'KXX'"):
        load_op4("P", "plate.op4", "short.bdf", stiffness_name="KXX", base=tmp_path)
    (tmp_path / "cp.bdf").write_text("GRID,1,5,0.,0.,0.\n")
    with pytest.raises(ModelError, match="CP=5"):
        read_bdf_numbering(tmp_path / "cp.bdf")
