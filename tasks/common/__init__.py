"""Shared task framework: the base class, builders, palette and registry."""
