"""An example task package for maniskill-dda that lives outside its repository.

Installed, it declares the entry point ``example = "mdda_example_tasks"`` in the group
``maniskill_dda.tasks``; importing this package registers its tasks, so every `mdda` command
knows them.
"""

from mdda_example_tasks import push_cube_to_goal  # noqa: F401  (registers Example-PushCubeToGoal-v1)

__all__ = ["push_cube_to_goal"]
