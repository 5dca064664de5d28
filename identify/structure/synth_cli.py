"""``identify synth``: Craig–Bampton reduction and coupling of an assembly file.

    identify synth ASSEMBLY.toml [--json OUT] [--compare-full] [--plots DIR] [--model-out REDUCED.npz]

``identify plate-example`` (plate_example_cli) prints and writes through
the same table and outputs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import write_atomic, write_text_atomic

HELP = "Craig–Bampton reduction and coupling of substructures (Eqs. 4–26)"

MODEL_FORMAT = "finrig-reduced-model/1"


def add_arguments(p):
    p.add_argument("assembly", help="assembly file (.toml): substructures, interfaces, connections, springs")
    p.add_argument("--json", metavar="OUT", help="write frequencies, modes used and reduced size as JSON")
    p.add_argument("--compare-full", action="store_true",
                   help="also solve the assembled full model: full_model_hz, error_percent, mac")
    p.add_argument("--plots", metavar="DIR", help="write mode shapes over the mesh and the MAC image")
    p.add_argument("--model-out", metavar="REDUCED.npz",
                   help="write reduced M, K, recovery matrix T and DOF bookkeeping (docs/reduced_model.md)")


def print_table(js, paper=None):
    has_full = "full_model_hz" in js
    if paper:
        print("mode | paper: full Hz   CB Hz     err %  MAC   | ours: full Hz    CB Hz     err %   MAC")
    elif has_full:
        print("mode   full model Hz   Craig–Bampton Hz   error %     MAC")
    else:
        print("mode   Craig–Bampton Hz")
    f = js["frequencies_hz"]
    for i, v in enumerate(f):
        if paper and i < len(paper):
            pf = paper[i]
            print(f"{i + 1:4d} | {pf[0]:13.3f} {pf[1]:9.3f} {pf[2]:8.3f} {pf[3]:6.3f} | "
                  f"{js['full_model_hz'][i]:13.3f} {v:9.3f} {js['error_percent'][i]:8.3f} {js['mac'][i]:7.4f}")
        elif paper:
            continue
        elif has_full and i < len(js["full_model_hz"]):
            print(f"{i + 1:4d}   {js['full_model_hz'][i]:13.3f}   {v:16.3f}   {js['error_percent'][i]:7.3f}"
                  f"   {js['mac'][i]:.4f}")
        else:
            print(f"{i + 1:4d}   {v:16.3f}")


def write_outputs(args, res, asm):
    js = res["json"]
    c = res["coupled"]
    if args.json:
        write_text_atomic(args.json, json.dumps(js, indent=2) + "\n")
        print(f"wrote {args.json}")
    if getattr(args, "model_out", None):
        write_model(Path(args.model_out), c)
        print(f"wrote {args.model_out}")
    if args.plots:
        from .coupling import recover
        from .plots import mac_figure, mode_shapes_figure
        d = Path(args.plots)
        d.mkdir(parents=True, exist_ok=True)
        p = mode_shapes_figure(c, recover(c), c.frequencies_hz(), d / "mode_shapes.png")
        if p:
            print(f"wrote {p}")
        if "mac_matrix" in res:
            print(f"wrote {mac_figure(res['mac_matrix'], d / 'mac.png')}")


def write_model(path: Path, c):
    """The reduced model file: see docs/reduced_model.md."""
    from .coupling import recovery_matrix
    T, g, offsets = recovery_matrix(c)
    names = list(c.reduced)
    n_phys = T.shape[0]
    owner = np.full(n_phys, -1)
    row = np.full(n_phys, -1)
    node = np.full(n_phys, -1)
    comp = np.full(n_phys, -1)
    for s, name in enumerate(names):
        sub = c.reduced[name].sub
        gs = g[offsets[name]:offsets[name] + sub.n]
        new = owner[gs] < 0
        owner[gs[new]] = s
        row[gs[new]] = np.flatnonzero(new)
        if sub.dof_map is not None:
            node[gs[new]] = sub.dof_map[new, 0]
            comp[gs[new]] = sub.dof_map[new, 1]
    cs = np.array([names.index(lab[0]) for lab in c.labels])
    ck = np.array([0 if lab[1] == "mode" else 1 for lab in c.labels])
    ci = np.array([lab[2] for lab in c.labels])
    data = dict(format=np.array(MODEL_FORMAT), K=c.Kc, M=c.Mc, T=T, frequencies_hz=c.frequencies_hz(),
                substructures=np.array(names), modes_used=np.array([c.reduced[n].n_modes for n in names]),
                interface_dof=np.array([c.reduced[n].n_interface for n in names]),
                coord_substructure=cs, coord_kind=ck, coord_index=ci,
                dof_substructure=owner, dof_row=row, dof_node=node, dof_component=comp,
                rigid_body_modes=np.array(c.n_rigid))

    def w(p):
        with open(p, "wb") as fh:
            np.savez(fh, **data)
    write_atomic(path, w, make_parents=True)


def run(args) -> int:
    from .assembly_file import read_assembly
    from .synthesis import run as synth
    asm, opts = read_assembly(args.assembly)
    res = synth(asm, opts["n_frequencies"], args.compare_full)
    js = res["json"]
    print(f"{args.assembly}: {len(asm.parts)} substructures, modes used "
          + ", ".join(f"{k} {v}" for k, v in js["modes_used"].items())
          + f"; reduced size {js['reduced_size']}"
          + (f"; {js['rigid_body_modes']} rigid-body modes" if js["rigid_body_modes"] else ""))
    print_table(js)
    write_outputs(args, res, asm)
    return 0
