"""maniskill-dda: 3D Diffuser Actor and baselines on RLBench/CALVIN-mirror ManiSkill tasks.

Importing the package registers every task with ManiSkill and gymnasium, and every policy
in the policy registry, then those of other packages (`maniskill_dda.plugins`: entry points of
the groups `maniskill_dda.tasks` and `maniskill_dda.policies`).
"""

__version__ = "0.1.0"

from maniskill_dda import policies, tasks  # noqa: E402,F401  (registers tasks and policies)
from maniskill_dda.plugins import load_plugins  # noqa: E402

load_plugins()  # the tasks and policies of other packages (entry points, MDDA_IMPORT)
