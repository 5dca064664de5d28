"""Simulated rig: one physics engine (``RigPhysics``) under every simulated instrument."""

from .config import RigConfig
from .physics import RigPhysics
from .record import SineStep, paper_stepped_sine_plan, simulate_recording

__all__ = ["RigConfig", "RigPhysics", "SineStep", "paper_stepped_sine_plan", "simulate_recording"]
