"""RLBench-mirror tasks, one module per task."""

from maniskill_dda.tasks.rlbench import (  # noqa: F401
    open_drawer,
)
