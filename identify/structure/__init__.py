"""Structural models of the fin: plate meshes, imported FE matrices,
Craig–Bampton reduction and the expanded substructure coupling of the
paper's section III (Eqs. 4–26)."""
