"""Batched, differentiable QP solvers for problems  min 1/2 z^T H z + g^T z  s.t.  G z <= h.

`solve_qp` dispatches to a backend and differentiates by the implicit function theorem on the KKT
conditions (`jax.custom_vjp`), so `jax.grad` through a solve works under `jit` and `vmap`.
"""

from flexjax.qp.rows import Layout
from flexjax.qp.solve import QPSolution, Settings, solve_qp
from flexjax.qp.status import MESSAGES, Status, combine, message

__all__ = ["Layout", "QPSolution", "Settings", "solve_qp", "Status", "MESSAGES", "combine", "message"]
