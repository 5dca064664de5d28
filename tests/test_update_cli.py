"""identify update end to end: files in (UFF 58, CSV, run file), JSON,
figures, the improved model for the synthesis, and one-line errors."""

import json
from pathlib import Path

import h5py
import numpy as np
import pyuff
import pytest
import scipy.io
import scipy.sparse as sp

from identify.cli import main
from identify.modal.frf_io import FRF, read_csv, read_uff, to_receptance, write_csv, write_uff
from identify.structure.importers import load_mtx, write_mtx
from identify.structure.model import Substructure
from modal_cases import FREQ, TRUE, plate_model, true_frfs, w_rows, write_model


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    d = tmp_path_factory.mktemp("upd")
    m = plate_model()
    rows = w_rows(m, 0.2)
    frfs = true_frfs(m, rows, int(rows[7]))
    return d, m, rows, frfs


def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_uff_mobility_end_to_end(case, capsys):
    d, m, rows, frfs = case
    model = write_model(d)
    write_uff(d / "meas.uff", frfs, "mobility")
    out = d / "res"
    rc = main(["update", str(model), str(d / "meas.uff"), "--json", str(out / "u.json"), "--plots", str(out),
               "--model-out", str(out / "A_improved")])
    assert rc == 0
    js = json.loads((out / "u.json").read_text())
    f = np.array([p["factor"] for p in js["parameters"]])
    assert np.max(np.abs(f / TRUE - 1)) < 1e-4
    assert [p["name"] for p in js["parameters"]] == ["root.K", "mid.K", "tip.K", "tip.M"]
    assert js["converged"] and js["stacked_rank"] == 4
    assert len(js["modes"]) >= 5
    for mo in js["modes"]:
        assert abs(mo["after_hz"] / mo["measured_hz"] - 1) < 0.005 and mo["mac_after"] > 0.98
    assert js["history"][-1]["max_change"] < js["tolerance"]
    assert js["measured_modes_by"].startswith("sdypy-EMA")
    for name in ("mobility.png", "mode_shapes.png", "iterations.png", "stabilisation.png"):
        assert (out / name).stat().st_size > 10_000
    # the improved model is an identify synth substructure, equal to the updated matrices
    toml = (out / "A_improved.toml").read_text()
    assert "[substructure.A]" in toml and 'stiffness = "A_improved_K.mtx"' in toml
    sub = load_mtx("A", "A_improved_M.mtx", "A_improved_K.mtx", "A_improved_dofs.txt", "A_improved_nodes.txt", out)
    Kt, Mt = m.matrices(TRUE)
    assert abs(sub.K - Kt).max() <= 1e-4 * abs(Kt).max()
    assert np.array_equal(sub.dof_map, m.sub.dof_map)


@pytest.mark.parametrize("quantity", ["receptance", "mobility", "accelerance"])
def test_uff_and_csv_convert_every_function_type(tmp_path, quantity):
    f = np.linspace(0.0, 200.0, 41)
    H = (1e-5 + 2e-6j) / (1 + 1j * f / 50)
    fr = FRF("x", (7, 3), (9, 3), f, H, "receptance")
    write_uff(tmp_path / "a.uff", [fr], quantity)
    write_csv(tmp_path / "a.csv", [fr], quantity)
    for got in (read_uff(tmp_path / "a.uff")[0], read_csv(tmp_path / "a.csv")[0]):
        assert got.response == (7, 3) and got.reference == (9, 3) and got.quantity == quantity
        assert np.allclose(got.H[1:], H[1:], rtol=1e-9, atol=0)
        assert got.H[0] == H[0] if quantity == "receptance" else np.isnan(got.H[0])


def test_uff_negative_direction_flips_the_sign(tmp_path):
    f = np.linspace(1.0, 10.0, 10)
    H = np.ones(10) * (1 + 1j)
    d = pyuff.prepare_58(func_type=4, rsp_node=3, rsp_dir=-3, ref_node=5, ref_dir=3, ordinate_spec_data_type=8,
                         orddenom_spec_data_type=13, abscissa_spec_data_type=18, data=H, x=f, binary=0)
    pyuff.UFF(str(tmp_path / "n.uff")).write_sets([d], mode="overwrite")
    got = read_uff(tmp_path / "n.uff")[0]
    assert got.response == (3, 3) and np.allclose(got.H, -H)


def test_run_file_impact_results(case, tmp_path, capsys):
    d, m, rows, frfs = case
    model = write_model(tmp_path, extra="ema = false")
    with h5py.File(tmp_path / "run.h5", "w") as h:
        g = h.create_group("runs/impact1/frf")
        for k, fr in enumerate(frfs):
            p = g.create_group(f"p{k:02d}")
            p["frequency_hz"] = fr.freq_hz
            p["H1"] = 1j * 2 * np.pi * fr.freq_hz * fr.H
            p["H2"] = p["H1"][()]
            p["coherence"] = np.ones_like(fr.freq_hz)
            p.attrs.update(response_node=fr.response[0], response_component=fr.response[1],
                           reference_node=fr.reference[0], reference_component=fr.reference[1], quantity="mobility")
    assert main(["update", str(model), str(tmp_path / "run.h5"), "--json", str(tmp_path / "o.json")]) == 0
    js = json.loads((tmp_path / "o.json").read_text())
    assert np.max(np.abs(np.array([p["factor"] for p in js["parameters"]]) / TRUE - 1)) < 1e-4


def _bad(capsys, argv, *words):
    assert main(argv) == 2
    line = _err(capsys)
    assert line.startswith("identify: error: ")
    for w in words:
        assert w in line, line
    return line


def test_uff_with_a_time_response_or_unknown_ordinate(tmp_path, capsys):
    model = write_model(tmp_path)
    f = np.linspace(1, 100, 10)
    base = dict(rsp_node=1, rsp_dir=3, ref_node=1, ref_dir=3, orddenom_spec_data_type=13, binary=0, x=f)
    pyuff.UFF(str(tmp_path / "t.uff")).write_sets(
        [pyuff.prepare_58(func_type=1, ordinate_spec_data_type=8, data=np.ones(10), **base)], mode="overwrite")
    _bad(capsys, ["update", str(model), str(tmp_path / "t.uff")], "t.uff", "function type 1", "time response")
    pyuff.UFF(str(tmp_path / "o.uff")).write_sets(
        [pyuff.prepare_58(func_type=4, ordinate_spec_data_type=0, data=np.ones(10) * 1j, **base)], mode="overwrite")
    _bad(capsys, ["update", str(model), str(tmp_path / "o.uff")], "o.uff", "ordinate data type 0")
    pyuff.UFF(str(tmp_path / "z.uff")).write_sets(
        [pyuff.prepare_58(func_type=0, ordinate_spec_data_type=8, data=np.ones(10) * 1j, **base)], mode="overwrite")
    _bad(capsys, ["update", str(model), str(tmp_path / "z.uff")], "function type 0", "unknown")


def test_point_absent_from_the_dof_map(case, tmp_path, capsys):
    d, m, rows, frfs = case
    model = write_model(tmp_path)
    bad = [FRF("x", (999, 3), frfs[0].reference, frfs[0].freq_hz, frfs[0].H, "receptance")] + frfs[1:]
    write_csv(tmp_path / "m.csv", bad)
    line = _bad(capsys, ["update", str(model), str(tmp_path / "m.csv"), "--json", str(tmp_path / "x.json")],
                "m.csv", "node 999 component 3", "not a DOF")
    assert not (tmp_path / "x.json").exists()
    rot = [FRF("x", (frfs[0].response[0], 6), frfs[0].reference, frfs[0].freq_hz, frfs[0].H, "receptance")]
    write_csv(tmp_path / "r.csv", rot)
    _bad(capsys, ["update", str(model), str(tmp_path / "r.csv")], "component 6")


def test_frequency_axis_outside_the_model_range(case, tmp_path, capsys):
    d, m, rows, frfs = case
    model = write_model(tmp_path)
    f = np.linspace(1e3, 5e6, 50)       # beyond the highest natural frequency of a 105-DOF mesh
    write_csv(tmp_path / "hi.csv", [FRF("x", frfs[0].response, frfs[0].reference, f, np.ones(50) * 1e-9j, "receptance")])
    _bad(capsys, ["update", str(model), str(tmp_path / "hi.csv")], "hi.csv", "beyond the model's range")
    model2 = write_model(tmp_path, extra="f_min_hz = 2000.0\nf_max_hz = 3000.0")
    write_csv(tmp_path / "lo.csv", frfs[:2])
    _bad(capsys, ["update", str(model2), str(tmp_path / "lo.csv")], "outside the measured frequency axis")


def test_csv_errors(tmp_path, capsys):
    model = write_model(tmp_path)
    (tmp_path / "h.csv").write_text("frequency_hz,real,imag\n1,2,3\n")
    _bad(capsys, ["update", str(model), str(tmp_path / "h.csv")], "h.csv", "response_node")
    (tmp_path / "q.csv").write_text("frequency_hz,response_node,response_component,reference_node,"
                                    "reference_component,quantity,real,imag\n1,1,3,1,3,inertance,1,0\n")
    _bad(capsys, ["update", str(model), str(tmp_path / "q.csv")], "line 2", "inertance")


def _two_plates(tmp_path):
    """Two unconnected copies of the plate in one model: a group on the second
    is invisible to rows measured on the first."""
    m = plate_model()
    s = m.sub
    n = s.n
    K = sp.block_diag([s.K, s.K]).tocsr()
    M = sp.block_diag([s.M, s.M]).tocsr()
    dm = np.vstack([s.dof_map, s.dof_map + [1000, 0]])
    ids = np.concatenate([s.node_ids, s.node_ids + 1000])
    xyz = np.vstack([s.coords, s.coords + [0, 0.5, 0]])
    write_mtx(Substructure("AB", K, M, dm, ids, xyz), tmp_path / "ab")
    K1 = sp.block_diag([s.K, sp.csr_matrix((n, n))]).tocsr()
    K2 = sp.block_diag([sp.csr_matrix((n, n)), s.K]).tocsr()
    for name, A in (("k1", K1), ("k2", K2)):
        scipy.io.mmwrite(str(tmp_path / f"{name}.mtx"), sp.coo_matrix(A), symmetry="symmetric", precision=17)
    scipy.io.mmwrite(str(tmp_path / "small.mtx"), sp.coo_matrix(s.K), symmetry="symmetric", precision=17)
    head = ('[model]\nname = "AB"\nloss_factor = 0.01\nmass = "ab_M.mtx"\nstiffness = "ab_K.mtx"\n'
            'dof_map = "ab_dofs.txt"\nnodes = "ab_nodes.txt"\n')
    return m, head


def test_identifiability_errors(tmp_path, capsys):
    m, head = _two_plates(tmp_path)
    rows = w_rows(m, 0.2)
    write_csv(tmp_path / "m.csv", true_frfs(m, rows, int(rows[7]), factors=np.ones(4)))
    (tmp_path / "g.toml").write_text(head + '[[group]]\nname = "first"\nstiffness = "k1.mtx"\n'
                                            '[[group]]\nname = "second"\nstiffness = "k2.mtx"\n')
    _bad(capsys, ["update", str(tmp_path / "g.toml"), str(tmp_path / "m.csv")],
         "second.K cannot be identified", "do not respond")
    (tmp_path / "d.toml").write_text(head + '[[group]]\nname = "one"\nstiffness = "k1.mtx"\n'
                                            '[[group]]\nname = "same"\nstiffness = "k1.mtx"\n')
    _bad(capsys, ["update", str(tmp_path / "d.toml"), str(tmp_path / "m.csv")], "rank 1 < 2", "one.K", "same.K")


def test_group_matrix_of_the_wrong_size(tmp_path, capsys):
    m, head = _two_plates(tmp_path)
    write_csv(tmp_path / "m.csv", true_frfs(m, w_rows(m, 0.2)[:3], 10, factors=np.ones(4)))
    (tmp_path / "w.toml").write_text(head)
    (tmp_path / "groups.toml").write_text('[[group]]\nname = "g"\nstiffness = "small.mtx"\n')
    _bad(capsys, ["update", str(tmp_path / "w.toml"), str(tmp_path / "m.csv"), "--groups", str(tmp_path / "groups.toml")],
         "small.mtx", "105×105", "expected 210×210")


def test_model_file_errors(tmp_path, capsys):
    p = write_model(tmp_path, extra="regularisation = \"lasso\"")
    write_csv(tmp_path / "m.csv", [FRF("x", (1, 3), (1, 3), FREQ, np.ones(FREQ.size) * 1e-6j, "receptance")])
    _bad(capsys, ["update", str(p), str(tmp_path / "m.csv")], "regularisation", "lasso")
    p = write_model(tmp_path)
    p.write_text(p.read_text().replace("[[group]]\nname = \"root\"\n", "[[group]]\nname = \"root\"\ncolour = 1\n"))
    _bad(capsys, ["update", str(p), str(tmp_path / "m.csv")], "unknown key 'colour'")
    q = write_model(tmp_path)
    q.write_text(q.read_text().replace("region = [[0, 0], [0.1, 0.2]]", "region = [[5, 5], [6, 6]]"))
    _bad(capsys, ["update", str(q), str(tmp_path / "m.csv")], "'root'", "selects no element")
