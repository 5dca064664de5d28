"""The full loop on the simulated rig: ``rigctl run`` of an impact plan on the
free–free plate whose TRUE group factors differ from the analytical model
(rigctl.sim.modal_rig), then ``identify update`` on the run file recovers the
factors, and its EMA finds the true natural frequencies.  Also the plan's
rejections (double hit, overload) and its bad-input lines.

The plate is the full built-in one (105 DOF); the plan measures 21 points with
2 averages (the example plan docs/plans/impact-plate.toml has 3) to keep the
test short."""

import io
import json
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import tomllib

from identify.cli import main as identify_main
from rigctl.cli import main as rigctl_main
from rigctl.plans import PlanError, load_plan, plan_from_dict
from rigctl.sim.modal_rig import DEFAULT_MODEL_TOML, DEFAULT_TRUE_FACTORS, ModalPhysics

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "plans" / "impact-plate.toml"


def plan_file(tmp_path, **keys):
    d = tomllib.loads(EXAMPLE.read_text())
    d.update(keys)
    lines = []
    for k, v in d.items():
        if isinstance(v, dict):
            continue
        lines.append(f"{k} = {json.dumps(v)}")
    lines.append("[limits]")
    lines += [f"{k} = {json.dumps(v)}" for k, v in d["limits"].items()]
    p = tmp_path / "plan.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_run_impact_on_the_simulated_plate_then_update_recovers_the_true_factors(tmp_path, capsys):
    plan = plan_file(tmp_path, averages=2)
    run = tmp_path / "plate.h5"
    assert rigctl_main(["run", str(plan), "--sim", "--fast", "--yes", "--out", str(run)]) == 0
    out = capsys.readouterr().out
    assert "point p009: LDV at node 9 component 3, hammer at node 9 component 3: 2 hits" in out
    assert "# wrote the FRFs of 21 points into" in out
    with h5py.File(run, "r") as f:
        (name,) = list(f["runs"])
        frf = f["runs"][name]["frf"]
        assert len(frf) == 21
        g = frf["p017"]
        assert dict(g.attrs)["response_node"] == 17 and g.attrs["reference_node"] == 9
        assert g.attrs["quantity"] == "mobility" and g["averages"][()] == 2 and g["done"][()] == 1
        assert g["H1"].dtype == np.complex128 and g["H1"].shape == g["frequency_hz"].shape
        coh = g["coherence"][()]
        fr = g["frequency_hz"][()]
        assert np.median(coh[(fr > 40) & (fr < 700)]) > 0.99
        kinds = [k.decode() if isinstance(k, bytes) else k for k in f["runs"][name]["events"]["kind"]]
        assert kinds.count("frf") == 21
    model = tmp_path / "model.toml"
    model.write_text(DEFAULT_MODEL_TOML + "\n[update]\nf_min_hz = 40.0\nf_max_hz = 700.0\n")
    js = tmp_path / "u.json"
    assert identify_main(["update", str(model), str(run), "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    got = {p["name"]: p["factor"] for p in res["parameters"]}
    for k, want in DEFAULT_TRUE_FACTORS.items():
        assert abs(got[k] / want - 1) < 0.02, (k, got[k], want)
    truth = ModalPhysics().true_frequencies_hz
    measured = [m["measured_hz"] for m in res["modes"]]
    assert len(measured) >= 5
    for fm in measured:
        assert np.min(np.abs(truth / fm - 1)) < 0.005
    assert min(m["mac_after"] for m in res["modes"]) > 0.95


def test_double_hits_and_overloads_are_rejected_with_the_reason_and_hit_again(tmp_path, capsys):
    cfg = tmp_path / "sim.toml"
    # hit numbers of the whole run: 1 doubles, 2 overloads (the operator hits again)
    cfg.write_text("[hammer]\ndouble_hits = [1]\noverload_hits = [2]\n")
    plan = plan_file(tmp_path, points=[9, 17], averages=2)
    run = tmp_path / "r.h5"
    assert rigctl_main(["run", str(plan), "--sim", "--fast", "--yes", "--sim-config", str(cfg),
                        "--out", str(run)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"p009 hit 2: rejected: double hit: a second impact [\d.]+ ms after the first", out)
    assert re.search(r"p009 hit 3: rejected: force overload: peak 21\d\.?\d* N >= 211\.\d N", out)
    with h5py.File(run, "r") as f:
        g = f["runs"][list(f["runs"])[0]]["frf"]["p009"]
        assert g["averages"][()] == 2 and g["rejected"][()] == 2
        reasons = g["rejections"][()].decode()
        assert "double hit" in reasons and "force overload" in reasons


@pytest.mark.parametrize("keys, message", [
    ({"points": []}, r"points is empty: expected the node ids"),
    ({"points": [1, 2.5]}, r"points\[1\] = 2.5: expected a node id"),
    ({"points": [1, 1]}, r"a node appears twice"),
    ({"point_order": [1]}, r"point_order: expected every node of points exactly once"),
    ({"roving": "both"}, r"roving = 'both': expected one of response, reference"),
    ({"reference_node": 0}, r"reference_node is not set"),
    ({"averages": 0}, r"averages = 0, max_rejects = 10: expected averages >= 1"),
    ({"exponential_end": 0.0}, r"exponential_end = 0.0: expected 0 < e <= 1"),
    ({"frf_max_hz": 9000.0}, r"frf_max_hz = 9000 Hz: expected <= 0.45"),
    ({"levels": [400.0]}, r"levels\[0\] = 400 N: peak force 400 N exceeds limits.force_n = 250 N"),
])
def test_bad_impact_plans_get_one_line_naming_the_key(keys, message):
    d = {"kind": "impact", "points": [1, 2], "reference_node": 9}
    d.update(keys)
    with pytest.raises(PlanError, match=message):
        plan_from_dict(d).validate(simulated=True)


def test_the_example_plan_is_valid_and_the_cli_refuses_a_bad_sim_config(tmp_path, capsys):
    plan = load_plan(EXAMPLE, simulated=True)
    assert plan.kind == "impact" and len(plan.visits()) == 21
    bad = tmp_path / "sim.toml"
    bad.write_text("[hammer]\ntip = 3\n")
    assert rigctl_main(["run", str(EXAMPLE), "--sim", "--fast", "--yes", "--sim-config", str(bad),
                        "--out", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err
    assert "sim.toml: hammer: unknown key 'tip'" in err and "Traceback" not in err
    assert not (tmp_path / "x.h5").exists()


def test_reference_roving_gives_the_reciprocal_frf_and_the_prompt_waits_for_enter(
        tmp_path, capsys, monkeypatch):
    # response roving: LDV at 17, hammer at 9
    a = tmp_path / "a.h5"
    assert rigctl_main(["run", str(plan_file(tmp_path, points=[17], averages=1)), "--sim",
                        "--fast", "--yes", "--out", str(a)]) == 0
    # reference roving, prompted: hammer at 17, LDV at 9; Enter is pressed once
    monkeypatch.setattr("sys.stdin", io.StringIO("\n"))
    b = tmp_path / "b.h5"
    plan = plan_file(tmp_path, points=[17], averages=1, roving="reference", prompt="enter")
    assert rigctl_main(["run", str(plan), "--sim", "--fast", "--out", str(b)]) == 0
    out = capsys.readouterr().out
    assert ("point p017: LDV at node 9 component 3, hammer at node 17 component 3: 1 hits; "
            "press Enter when ready") in out
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        ga = fa["runs"][list(fa["runs"])[0]]["frf"]["p017"]
        gb = fb["runs"][list(fb["runs"])[0]]["frf"]["p017"]
        assert (gb.attrs["response_node"], gb.attrs["reference_node"]) == (9, 17)
        f = ga["frequency_hz"][()]
        band = (f > 40) & (f < 700)
        ha, hb = ga["H1"][()][band], gb["H1"][()][band]
        # Maxwell's reciprocity: H(9, 17) = H(17, 9), here within the processing's accuracy
        assert np.median(np.abs(hb / ha - 1)) < 0.005
    # no answer at the prompt: one line, exit status of a stopped run, no traceback
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert rigctl_main(["run", str(plan), "--sim", "--fast", "--out", str(tmp_path / "c.h5")]) != 0
    err = capsys.readouterr().err
    assert "no answer at the prompt for point p017" in err and "Traceback" not in err


def test_rigctl_run_impact_is_the_example_plan_file():
    """`rigctl run impact` (a built-in name the kind's module brings) is the plan of
    docs/plans/impact-plate.toml but for its name; an unknown name lists it."""
    import dataclasses

    from rigctl.plans import PlanError, builtin_names, load_plan

    assert "impact" in builtin_names()
    built = load_plan("impact", simulated=True)
    doc = load_plan(Path(__file__).parents[1] / "docs" / "plans" / "impact-plate.toml",
                    simulated=True)
    a, b = dataclasses.asdict(built), dataclasses.asdict(doc)
    for key in ("name", "source"):
        a.pop(key, None)
        b.pop(key, None)
    assert a == b
    with pytest.raises(PlanError, match=r"built-in plans: stepped-sine, sweep, random, impact"):
        load_plan("impactt")
