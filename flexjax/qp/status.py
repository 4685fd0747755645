"""Per-instance solver outcomes, as integer arrays that batch and combine.

Codes are ordered by severity, so the outcome of several solves (a closed loop, a batch) is their
maximum: `combine(statuses) = max`.
"""

from __future__ import annotations

import enum

import jax.numpy as jnp


class Status(enum.IntEnum):
    SOLVED = 0
    MAX_ITERATIONS = 1
    PRIMAL_INFEASIBLE = 2
    BAD_INPUT = 3

    @property
    def message(self) -> str:
        return MESSAGES[self]


MESSAGES = {
    Status.SOLVED: "solved: KKT residuals and complementarity below tolerance",
    Status.MAX_ITERATIONS: (
        "not converged within the fixed number of iterations: raise SolverConfig.iterations or "
        "loosen SolverConfig.tol"
    ),
    Status.PRIMAL_INFEASIBLE: (
        "primal infeasible: no CoP/footstep plan satisfies the limits (check step_max, lateral_min, "
        "cop margins and the state: the robot may already be falling)"
    ),
    Status.BAD_INPUT: "bad input: the QP data contained NaN or inf; outputs are zeros",
}


def combine(status, axis=None):
    """Worst status over `axis` (statuses are ordered by severity)."""
    return jnp.max(jnp.asarray(status), axis=axis)


def message(code) -> str:
    """Human-readable message for an integer status code."""
    return Status(int(code)).message
