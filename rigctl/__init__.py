"""Shaker-rig control for the fin hinge test: instrument drivers, simulated instruments and runs."""
