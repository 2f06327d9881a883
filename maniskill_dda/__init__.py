"""maniskill-dda: 3D Diffuser Actor and baselines on RLBench/CALVIN-mirror ManiSkill tasks.

Importing the package registers every task with ManiSkill and gymnasium, and every policy
in the policy registry.
"""

__version__ = "0.1.0"

from maniskill_dda import policies, tasks  # noqa: E402,F401  (registers tasks and policies)
