"""flexjax: the flexible MPC gait generator of Dong et al. 2020 in JAX (batched, differentiable).

The public API: configure (`MPCConfig`, `SolverConfig`, `Params`), plan one solve (`plan`), run the
closed loop (`simulate`, `Push`), and measure robustness (`max_recoverable_push`, `capture_limit`).
"""

from flexjax.config import MPCConfig, Params, SolverConfig, validate_params
from flexjax.exceptions import ConfigError, FlexjaxError, ParamsError, StateError
from flexjax.gait import GaitState, initial_state
from flexjax.mpc import Plan, advance_solution, build_qp, plan
from flexjax.qp import Status, solve_qp
from flexjax.capture import capture_limit
from flexjax.closed_loop import Push, Trajectory, simulate
from flexjax.search import MaxPush, max_recoverable_push

__all__ = [
    "MPCConfig", "Params", "SolverConfig", "validate_params",
    "FlexjaxError", "ConfigError", "ParamsError", "StateError",
    "GaitState", "Plan", "advance_solution", "build_qp", "initial_state", "plan",
    "Push", "Trajectory", "simulate",
    "Status", "solve_qp", "capture_limit", "MaxPush", "max_recoverable_push",
]
__version__ = "0.1.0"
