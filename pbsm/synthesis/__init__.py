"""Gain synthesis: tune a controller's parameters for tracking under safety constraints on every arm of
an ensemble of plausible arms (``pbsm tune``).

:mod:`pbsm.synthesis.space` is the search space (the bounds a controller declares, log-scaled to the
unit cube), :mod:`pbsm.synthesis.evaluation` measures candidates on an ensemble (the objective and the
constraints, through the ensembles' batched closed loop and :mod:`pbsm.scenarios.linearize`), and
:mod:`pbsm.synthesis.tune` runs CMA-ES over them with a resumable log and writes the tuned values as a
partial controllers file.
"""
