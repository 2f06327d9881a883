"""maniskill-dda: 3D Diffuser Actor and baselines on RLBench/CALVIN-mirror ManiSkill tasks.

Importing the package registers every task with ManiSkill and gymnasium.
"""

__version__ = "0.1.0"

from maniskill_dda import tasks  # noqa: E402,F401  (registers the tasks)
