"""Ablation sweeps: declarative sweep files, a resumable runner (local processes or Ray), and the aggregate.

- :mod:`.spec`: the sweep file format and its expansion into training and evaluation points;
- :mod:`.executors`: the local process pool and the Ray backend, both around one job function;
- :mod:`.runner`: `mdda sweep run`, which runs only what is missing;
- :mod:`.aggregate`: `mdda sweep report`, tables per axis, bootstrap verdicts and a plot.
"""

from maniskill_dda.sweeps.spec import SweepSpec, load_sweep

__all__ = ["SweepSpec", "load_sweep"]
