"""Reimplemented baselines (Act3D, 2D Diffuser Actor, DP3-style), importable as `maniskill_dda.baselines`."""
