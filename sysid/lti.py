"""Discrete-time linear controllers as the bench simulator runs them.

The simulator takes any controller that can be written as a discrete
state-space model from named measured signals to the motor torque command:

    x[k+1] = A x[k] + B u[k],     T_M[k] = C x[k] + D u[k]

``inputs`` names the entries of ``u`` from :data:`CONTROLLER_INPUTS`. The
evaluation stage builds its controllers from low-order blocks and hands the
simulator their state-space realization; ``sysid`` never imports them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CONTROLLER_INPUTS", "DiscreteLTI"]

#: Signals a controller may read at sample k: the joint torque reference,
#: the measured joint torque, the measured (quantized) angles, the injected
#: excitation ``r`` and a position reference for the motor angle.
CONTROLLER_INPUTS = ("tau_ref", "tau_s", "theta_m", "theta_l", "r", "theta_ref")


@dataclass(frozen=True)
class DiscreteLTI:
    """Discrete state-space controller; output is the motor torque command [N m]."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    inputs: tuple
    sample_time: float

    def __post_init__(self) -> None:
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        n = A.shape[0] if A.size else 0
        A = A.reshape(n, n)
        B = np.asarray(self.B, dtype=float).reshape(n, len(self.inputs))
        C = np.asarray(self.C, dtype=float).reshape(1, n)
        D = np.asarray(self.D, dtype=float).reshape(1, len(self.inputs))
        unknown = [i for i in self.inputs if i not in CONTROLLER_INPUTS]
        if unknown:
            raise ValueError(f"controller input {unknown[0]!r}: expected one of {CONTROLLER_INPUTS}")
        for name, value in (("A", A), ("B", B), ("C", C), ("D", D)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "inputs", tuple(self.inputs))

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def run(self, U: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """Reference recursion over input rows ``U`` (shape (N, n_inputs)); returns T_M (N,)."""
        U = np.asarray(U, dtype=float)
        x = np.zeros(self.n_states) if x0 is None else np.array(x0, dtype=float)
        y = np.empty(len(U))
        c, d = self.C[0], self.D[0]
        for k, u in enumerate(U):
            y[k] = c @ x + d @ u
            x = self.A @ x + self.B @ u
        return y
