"""Named scenarios of the paper (Figs. 8-11, 14-15), as (config, params, initial state, push, duration)."""

from __future__ import annotations

import dataclasses

import numpy as np

from flexjax.config import WEIGHT_SETS, MPCConfig, Params
from flexjax.exceptions import ConfigError
from flexjax.gait import GaitState, initial_state
from flexjax.closed_loop import Push

SIZES = {"herdt": MPCConfig.herdt, "fine": MPCConfig.fine, "paper": MPCConfig.paper}


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    config: MPCConfig
    params: Params
    init: GaitState
    push: Push
    duration_s: float

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s / self.config.T))


def _x0_state(params, config, com_vel):
    # The paper's x0 = [0, c_dot_x, 0, 0, 0 | 0, c_dot_y, 0, 0.1, -0.1]: feet at y = +-0.1, right foot stance.
    return initial_state(params, config, com=(0.0, 0.0), com_vel=com_vel, stance=(0.0, -0.1), other=(0.0, 0.1))


def _search_a6(params: Params, timing: str) -> Params:
    """With searched step timing, a6 from the "search" weight set (the price of a step duration away
    from t_step, which only the search sees; `flexjax.step_search`); else `params` as they are."""
    if timing != "search":
        return params
    return params.replace(weights=np.concatenate([np.asarray(params.weights, float)[:5], [WEIGHT_SETS["search"][5]]]))


def make(name: str, *, size: str = "herdt", weights: str = "tracking") -> Scenario:
    """Build a named scenario.

    Names:
        walk_push_variable / walk_push_fixed / walk_push_search / walk_push_exact: walking from x0
            (c_dot_x = 0.2 m/s), v_ref = (0.5, 0.1) m/s, push (0.3, 0.1) m/s at the start of the 5th
            step; rotated double support (eq. 20); variable (the paper), fixed (Herdt et al.), searched
            (`flexjax.step_search`; it takes its a6, the price of a duration away from t_step, from
            the "search" weight set whatever `weights` names) or exact DCM step timing
            (`flexjax.dcm_timing`) (Figs. 8-11).
        recover_one / recover_multi: push recovery from an initial CoM velocity (0.5, 0.2) m/s with
            step limits (0.5, 0.3) m; one-step mode (Fig. 7a, Fig. 14) with the rotated double support,
            multi-step mode (Fig. 7b, Fig. 15) with the midpoint box of eq. (22); variable timing, or
            searched or exact with the suffix _search or _exact (recover_one_search, recover_multi_exact).
    """
    if size not in SIZES:
        raise ConfigError(f"size {size!r} unknown; choose one of {sorted(SIZES)}")
    base = SIZES[size]
    if name in ("walk_push_variable", "walk_push_fixed", "walk_push_search", "walk_push_exact"):
        timing = name.rsplit("_", 1)[1]
        config = base(timing=timing, ds_form="rotated", objective="walk")
        params = Params.with_weights(weights, v_ref=np.array([0.5, 0.1]))
        params = _search_a6(params, timing)
        init = _x0_state(params, config, (0.2, 0.0))
        push = Push(dv=np.array([0.3, 0.1]), step=np.asarray(4), k=np.asarray(0))
        return Scenario(name, f"walking push at the 5th step, {timing} timing", config, params, init, push, 8.0)
    if name in _RECOVERIES:
        one = name.startswith("recover_one")
        timing = name.rsplit("_", 1)[1] if name.endswith(("_search", "_exact")) else "variable"
        objective = "recover_one" if one else "recover_multi"
        config = base(objective=objective, ds_form="rotated" if one else "midpoint", timing=timing)
        params = _search_a6(Params.with_weights(weights, v_ref=np.array([0.0, 0.0]), step_max=np.array([0.5, 0.3])),
                            timing)
        init = _x0_state(params, config, (0.5, 0.2))
        return Scenario(name, f"push recovery from (0.5, 0.2) m/s, {'one' if one else 'multi'}-step mode, "
                              f"{timing} timing", config, params, init, Push.none(), 5.0)
    raise ConfigError(f"scenario {name!r} unknown; choose one of {NAMES}")


_RECOVERIES = tuple(f"recover_{mode}{t}" for mode in ("one", "multi") for t in ("", "_search", "_exact"))
NAMES = ("walk_push_variable", "walk_push_fixed", "walk_push_search", "walk_push_exact") + _RECOVERIES
