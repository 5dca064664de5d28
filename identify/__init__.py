"""Offline identification of the fin's nonlinear hinge from stored shaker runs.

Never imports ``rigctl``: recordings flow one way, from the rig into run files
and from run files into models.
"""

__version__ = "0.1.0"
