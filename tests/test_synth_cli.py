"""``identify synth`` and ``identify plate-example`` end to end."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.io
import scipy.linalg as la
import scipy.sparse as sp

from identify.cli import main

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "structure"

TOML = """
[assembly]
n_frequencies = 8

[substructure.A]
mass = "plate_M.mtx"
stiffness = "plate_K.mtx"
dof_map = "plate_dofs.txt"
nodes = "plate_nodes.txt"
interface = [{ia}]
modes = 8

[substructure.B]
plate = {{ vertices = [[0.2, 0.0], [0.4, 0.0], [0.4, 0.1], [0.2, 0.1]], thickness = 0.002, E = 72e9, nu = 0.33, rho = 2800.0, divisions = [4, 3], first_node_id = 501 }}
interface_line = [[0.2, 0.0], [0.2, 0.1]]
cutoff_hz = 3000.0
{conns}
"""


def _write(tmp_path, extra_conn="", **repl):
    for f in FIX.glob("plate_*"):
        shutil.copy(f, tmp_path / f.name)
    ia = ", ".join(f"[{n}, {c}]" for n in (105, 110, 115, 120) for c in (3, 4, 5))
    conns = ""
    for a, b in zip((105, 110, 115, 120), (501, 506, 511, 516)):
        for c in (3, 4, 5):
            conns += f'[[connection]]\na = ["A", [{a}, {c}]]\nb = ["B", [{b}, {c}]]\n'
    text = TOML.format(ia=ia, conns=conns + extra_conn)
    for k, v in repl.items():
        text = text.replace(k, v)
    p = tmp_path / "asm.toml"
    p.write_text(text)
    return p


def test_synth_json_full_comparison_plots_and_model_file(tmp_path, capsys):
    p = _write(tmp_path)
    out = tmp_path / "out"
    rc = main(["synth", str(p), "--json", str(out / "r.json"), "--compare-full", "--plots", str(out),
               "--model-out", str(out / "red.npz")])
    assert rc == 0
    js = json.loads((out / "r.json").read_text())
    assert len(js["frequencies_hz"]) == 8 and js["modes_used"]["A"] == 8
    assert js["modes_used"]["B"] >= 1 and max(js["fixed_interface_hz"]["B"]) <= 3000.0
    assert js["reduced_size"] == 8 + js["modes_used"]["B"] + 12
    assert np.all(np.abs(js["error_percent"]) < 1.0) and min(js["mac"]) > 0.99
    assert np.all(np.array(js["frequencies_hz"]) >= np.array(js["full_model_hz"]) * (1 - 1e-9))
    assert (out / "mode_shapes.png").stat().st_size > 10_000 and (out / "mac.png").stat().st_size > 5_000
    z = np.load(out / "red.npz")
    assert str(z["format"]) == "finrig-reduced-model/1"
    f = np.sqrt(la.eigh(z["K"], z["M"], eigvals_only=True)) / 2 / np.pi
    assert np.allclose(f[:8], js["frequencies_hz"], rtol=1e-9)
    n_phys = js["full_model_dof"]
    assert z["T"].shape == (n_phys, js["reduced_size"])
    assert set(z["dof_component"]) == {3, 4, 5} and z["dof_node"].min() >= 101
    assert list(z["substructures"]) == ["A", "B"]
    assert "modes used A 8" in capsys.readouterr().out


def test_plate_example_prints_papers_and_our_columns(tmp_path, capsys):
    rc = main(["plate-example", "--json", str(tmp_path / "t2.json")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "paper" in out and "ours" in out and "22.617" in out and "779.171" in out
    js = json.loads((tmp_path / "t2.json").read_text())
    assert js["paper_table2"]["full_model_hz"][0] == 22.617
    assert len(js["full_model_hz"]) == 10 and js["modes_used"] == {"A": 3, "B": 7}


def _bad_matrix(tmp_path, name, A):
    scipy.io.mmwrite(str(tmp_path / name), sp.coo_matrix(A))


@pytest.mark.parametrize("setup, msg", [
    (lambda t: _write(t, **{"modes = 8": "modes = 8\nmodez = 3"}), "unknown key 'modez'"),
    (lambda t: _write(t, extra_conn='[[connection]]\na = ["C", 0]\nb = ["A", 0]\n'), "'C', which is not defined"),
    (lambda t: _write(t, extra_conn='[[spring]]\na = ["A", [105, 3]]\nb = ["B", [501, 3]]\nk = -1.0\n'),
     "negative spring stiffness"),
    (lambda t: _write(t, **{"[105, 3], ": "[105, 3], [105, 3], "}), "listed twice"),
    (lambda t: _write(t, **{"[105, 3], ": "[999, 3], "}), "no DOF \\(node 999"),
    (lambda t: (_write(t), _bad_matrix(t, "plate_M.mtx", np.eye(5)))[0], "mass matrix is 5×5 but stiffness is 48×48"),
    (lambda t: (_write(t), _bad_matrix(t, "plate_K.mtx", np.triu(np.ones((48, 48)))))[0], "not symmetric"),
    (lambda t: _write(t, **{"cutoff_hz = 3000.0": "cutoff_hz = 3000.0\n[assembly.x]"}), "not valid TOML|unknown key"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, setup, msg):
    import re
    p = setup(tmp_path)
    out = tmp_path / "out"
    rc = main(["synth", str(p), "--json", str(out / "r.json"), "--model-out", str(out / "m.npz")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("identify: error: ") and re.search(msg, err), err
    assert not out.exists() or not any(out.iterdir())          # nothing half-written


def test_unrestrained_assembly_exit_2(tmp_path, capsys):
    doc = """
[substructure.F]
plate = { vertices = [[0, 0], [0.1, 0], [0.1, 0.1], [0, 0.1]], thickness = 0.002, E = 72e9, nu = 0.33, rho = 2800.0, divisions = [3, 3], element = "tria" }
interface_line = [[0.1, 0.0], [0.1, 0.1]]
modes = 4
"""
    (tmp_path / "f.toml").write_text(doc)
    assert main(["synth", str(tmp_path / "f.toml")]) == 2
    err = capsys.readouterr().err
    assert "unrestrained (3 rigid-body mode(s))" in err and "free = true" in err
    (tmp_path / "f.toml").write_text("[assembly]\nfree = true\n" + doc)
    assert main(["synth", str(tmp_path / "f.toml"), "--compare-full", "--json", str(tmp_path / "f.json")]) == 0
    js = json.loads((tmp_path / "f.json").read_text())
    assert js["rigid_body_modes"] == 3 and js["frequencies_hz"][:3] == [0.0, 0.0, 0.0]
    assert abs(js["error_percent"][3]) < 1.0


def test_same_substructure_as_op4_and_bdf_gives_the_same_result(tmp_path):
    p = _write(tmp_path)
    shutil.copy(FIX / "plate.op4", tmp_path)
    shutil.copy(FIX / "plate.bdf", tmp_path)
    assert main(["synth", str(p), "--json", str(tmp_path / "mtx.json")]) == 0
    text = p.read_text().replace('mass = "plate_M.mtx"\nstiffness = "plate_K.mtx"\ndof_map = "plate_dofs.txt"\n'
                                 'nodes = "plate_nodes.txt"', 'op4 = "plate.op4"\nbdf = "plate.bdf"')
    assert "op4" in text
    (tmp_path / "op4.toml").write_text(text)
    assert main(["synth", str(tmp_path / "op4.toml"), "--json", str(tmp_path / "op4.json")]) == 0
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("mtx.json", "op4.json"))
    assert np.allclose(a["frequencies_hz"], b["frequencies_hz"], rtol=1e-10)
    assert a["reduced_size"] == b["reduced_size"]
