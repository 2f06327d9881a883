"""Policy interface, registry and checkpoint I/O."""

from maniskill_dda.policies import diffuser_actor  # noqa: F401  (registers the '3dda' policy)
