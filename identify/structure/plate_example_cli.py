"""``identify plate-example``: the paper's plate example (Fig. 6).

    identify plate-example [--modes-a 3] [--modes-b 7] [--k-theta 3] [--json OUT] [--plots DIR]
                           [--model-out REDUCED.npz] [--write-toml FILE]
"""

from __future__ import annotations

from pathlib import Path

from ..atomic import write_text_atomic
from .errors import ModelError
from .synth_cli import print_table, write_outputs

HELP = "the paper's plate example (Fig. 6): Table 2 reproduced beside the paper's"


def add_arguments(p):
    p.add_argument("--modes-a", type=int, default=3, help="fixed-interface modes of A (default 3, as the paper)")
    p.add_argument("--modes-b", type=int, default=7, help="fixed-interface modes of B (default 7, as the paper)")
    p.add_argument("--k-theta", type=float, default=3.0, help="torsional spring per hinge node [N·m/rad] (3)")
    p.add_argument("--json", metavar="OUT", help="write the results as JSON")
    p.add_argument("--plots", metavar="DIR", help="write mode shapes and the MAC image")
    p.add_argument("--model-out", metavar="REDUCED.npz", help="write the reduced model")
    p.add_argument("--write-toml", metavar="FILE", help="write the example's assembly file")


def run(args) -> int:
    import tomllib

    from .assembly_file import parse_assembly
    from .plate_example import PAPER_TABLE2, example_toml
    from .synthesis import run as synth
    if args.k_theta < 0:
        raise ModelError("--k-theta", f"negative spring stiffness {args.k_theta:g}; expected k ≥ 0")
    text = example_toml(args.modes_a, args.modes_b, args.k_theta)
    asm, opts = parse_assembly(tomllib.loads(text), "plate-example", Path("."))
    res = synth(asm, 10, compare_full=True)
    js = res["json"]
    js["paper_table2"] = {"full_model_hz": [r[0] for r in PAPER_TABLE2], "expanded_cb_hz": [r[1] for r in PAPER_TABLE2],
                          "error_percent": [r[2] for r in PAPER_TABLE2], "mac": [r[3] for r in PAPER_TABLE2]}
    print(f"plate example (paper's Fig. 6; geometry ours): K_theta = {args.k_theta:g} N·m/rad, "
          f"modes A {args.modes_a}, B {args.modes_b}, reduced size {js['reduced_size']}, "
          f"full model {js['full_model_dof']} DOF")
    print("Left: the paper's Table 2 (MSC/NASTRAN full model, its expanded CB). "
          "Right: ours (our full model solved directly, our expanded CB).")
    print_table(js, PAPER_TABLE2)
    if args.write_toml:
        write_text_atomic(args.write_toml, text)
        print(f"wrote {args.write_toml}")
    write_outputs(args, res, asm)
    return 0
