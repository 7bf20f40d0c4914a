"""The evaluation stage: joint-torque controllers, their replay on logs and their comparison.

``experiments.evaluate(...)`` is ``sysid evaluate`` and ``experiments.simulate(...)`` the bench
simulator with the closed-loop scenarios (:mod:`experiments.api`); the result type is
:class:`experiments.evaluation.Evaluation`. The computation modules are imported when first
used, so that importing the package is light.
"""

from __future__ import annotations

from .api import evaluate, simulate

__all__ = ["evaluate", "simulate", "Evaluation"]


def __getattr__(name: str):
    if name == "Evaluation":
        from .evaluation import Evaluation

        return Evaluation
    raise AttributeError(f"module 'experiments' has no attribute {name!r}")
