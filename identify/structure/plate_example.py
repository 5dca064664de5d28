"""The plate of the paper's numerical example (Fig. 6, Table 2), as an
assembly file.

The paper gives the material (E 72 GPa, ρ 2800 kg/m³, ν 0.33), the hinge
(four torsional springs, K_θ = 3 N·m/rad), three DOF per node, 12 interface
DOF per substructure and the modes used (3 and 7), but not the geometry.
Ours, chosen so that the first mode is near the paper's 22.6 Hz:

- substructure A: 0.10 m (chord, along the hinge) × 0.12 m, 3 mm thick,
  clamped along its root y = 0, 3 × 5 Quad4 elements;
- substructure B: 0.10 m × 0.148 m, 1 mm thick, outboard of the hinge line
  y = 0.12 m, 3 × 7 Quad4 elements;
- the hinge line holds 4 nodes of each mesh (12 interface DOF each): w and
  θy tied rigidly, θx (the rotation about the hinge axis) joined through one
  torsional spring K_θ per node.
"""

from __future__ import annotations

#: the paper's Table 2: full model (MSC/NASTRAN) Hz, expanded CB Hz, error %, MAC
PAPER_TABLE2 = [
    (22.617, 22.617, 0.000, 1.000), (78.909, 78.913, 0.006, 1.000), (173.539, 173.591, 0.030, 1.000),
    (262.653, 263.526, 0.332, 0.998), (405.576, 406.737, 0.286, 0.997), (410.891, 411.268, 0.092, 0.999),
    (493.391, 493.946, 0.112, 0.999), (580.348, 583.037, 0.463, 0.999), (732.554, 735.112, 0.349, 0.995),
    (779.171, 834.379, 7.085, 0.916),
]

CHORD, SPAN_A, SPAN_B = 0.10, 0.12, 0.148
THICK_A, THICK_B = 0.003, 0.001
DIV_CHORD, DIV_A, DIV_B = 3, 5, 7
FIRST_NODE_B = 1001


def example_toml(modes_a: int = 3, modes_b: int = 7, k_theta: float = 3.0) -> str:
    """Assembly file text of the example (node ids: A from 1, B from 1001)."""
    n = DIV_CHORD + 1
    # hinge nodes: A's last row of the mapped mesh, B's first row
    hinge_a = [1 + DIV_A * n + i for i in range(n)]
    hinge_b = [FIRST_NODE_B + i for i in range(n)]
    mat = "E = 72.0e9, nu = 0.33, rho = 2800.0, element = \"quad\""
    y0, y1 = SPAN_A, SPAN_A + SPAN_B
    lines = [
        "# Plate example of the paper's Fig. 6 / Table 2 (geometry ours; see README).",
        "[assembly]", "f_max_hz = 500.0", "n_frequencies = 12", "",
        "[substructure.A]",
        f"plate = {{ vertices = [[0.0, 0.0], [{CHORD}, 0.0], [{CHORD}, {y0}], [0.0, {y0}]], "
        f"thickness = {THICK_A}, {mat}, divisions = [{DIV_CHORD}, {DIV_A}], "
        f"clamp = [[[0.0, 0.0], [{CHORD}, 0.0]]] }}",
        f"interface = [{', '.join(f'[{a}, {c}]' for a in hinge_a for c in (3, 4, 5))}]",
        f"modes = {modes_a}", "",
        "[substructure.B]",
        f"plate = {{ vertices = [[0.0, {y0}], [{CHORD}, {y0}], [{CHORD}, {y1}], [0.0, {y1}]], "
        f"thickness = {THICK_B}, {mat}, divisions = [{DIV_CHORD}, {DIV_B}], first_node_id = {FIRST_NODE_B} }}",
        f"interface = [{', '.join(f'[{b}, {c}]' for b in hinge_b for c in (3, 4, 5))}]",
        f"modes = {modes_b}", "",
    ]
    for a, b in zip(hinge_a, hinge_b):
        for c in (3, 5):          # w and θy: rigid compatibility (Eq. 22)
            lines += ["[[connection]]", f"a = [\"A\", [{a}, {c}]]", f"b = [\"B\", [{b}, {c}]]", ""]
    for a, b in zip(hinge_a, hinge_b):   # θx about the hinge axis: torsional spring (Eqs. 23–24)
        lines += ["[[spring]]", f"a = [\"A\", [{a}, 4]]", f"b = [\"B\", [{b}, 4]]", f"k = {k_theta!r}",
                  "kind = \"torsional\"", ""]
    return "\n".join(lines)
