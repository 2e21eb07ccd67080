"""The paper's experiments as an importable package; ``examples/`` holds thin command lines over it.

* :mod:`~nn2mip.experiments.common` (console lines, atomic JSON/PNG, :class:`ResultsFile`),
  :mod:`~nn2mip.experiments.stats` (paired bootstrap intervals), :mod:`~nn2mip.experiments.plots`,
  :mod:`~nn2mip.experiments.sweep` (the case-per-file sweep harness).
* :mod:`~nn2mip.experiments.tasks` and :mod:`~nn2mip.experiments.pruning`: the cached
  collect -> train -> sparsify -> prune chain of the MLP tasks and its L1-pruning baseline.
* :mod:`~nn2mip.experiments.spectra`: open and closed loop over a saved spectrum.
* :mod:`~nn2mip.experiments.push` (Push-T), :mod:`~nn2mip.experiments.sorting`,
  :mod:`~nn2mip.experiments.gym` (CartPole, Reacher, rope), :mod:`~nn2mip.experiments.rl`
  (the planners against RL policies), and the cross-task studies
  (:mod:`~nn2mip.experiments.prediction`, :mod:`~nn2mip.experiments.ablation`,
  :mod:`~nn2mip.experiments.qualitative`).

Importing this package imports nothing heavy; each module imports what it needs.
"""
