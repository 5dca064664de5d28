"""The built-in modal test piece: a free–free aluminium plate of the paper's
wing A size (105 DOF) with three element groups, as an ``identify update``
model file, and the TRUE group factors the simulated rig gives it (so that
an update has something to find).  Used by ``rigctl.sim.modal_rig`` and the
tests."""

__all__ = ["PLATE_MODEL_TOML", "PLATE_TRUE_FACTORS"]

PLATE_MODEL_TOML = """\
[model]
name = "A"
loss_factor = 0.01

[model.plate]
vertices = [[0, 0], [0.3, 0], [0.3, 0.2], [0, 0.2]]
thickness = 0.002
E = 7.0e10
nu = 0.3
rho = 2700.0
divisions = [6, 4]
element = "tria"

[[group]]
name = "root"
region = [[0, 0], [0.1, 0.2]]

[[group]]
name = "mid"
region = [[0.1, 0], [0.2, 0.2]]

[[group]]
name = "tip"
region = [[0.2, 0], [0.3, 0.2]]
parameters = ["stiffness", "mass"]
"""

#: parameter name -> true factor (the others 1)
PLATE_TRUE_FACTORS = {"root.K": 1.2, "mid.K": 0.85, "tip.K": 1.1, "tip.M": 0.95}
