"""Static MPC configuration and the batchable, differentiable parameter pytree.

`MPCConfig` holds everything that changes array shapes or control flow (horizon length, number of
planned steps, sample period, constraint forms, objective, timing mode). It is a frozen, hashable
dataclass and is passed to jitted functions as a static argument.

`Params` holds the numbers of the paper's Table 2 (weights a1..a6, limits, omega^2, velocity
reference, timing). Its fields are pytree leaves, so a `Params` can be batched with `vmap` and
differentiated with `grad`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.exceptions import ConfigError, ParamsError

DSForm = Literal["rotated", "midpoint", "coincide", "hull"]
Objective = Literal["walk", "recover_one", "recover_multi"]
Timing = Literal["variable", "fixed", "search", "exact"]
Discretisation = Literal["exact", "taylor"]
CostScaling = Literal["time", "sample"]

DS_FORMS = ("rotated", "midpoint", "coincide", "hull")
OBJECTIVES = ("walk", "recover_one", "recover_multi")
TIMINGS = ("variable", "fixed", "search", "exact")
#: [s] the longest step duration `timing="search"` plans (its static grid of candidates, `flexjax.step_search`)
SEARCH_MAX_STEP_S = 1.0
DISCRETISATIONS = ("exact", "taylor")
COST_SCALINGS = ("time", "sample")
LANDINGS = ("sample", "exact")
SOLVERS = ("ipm", "osqp", "riccati")
#: `SolverConfig(backend="auto")`: horizons of at least this many samples solve stage-wise, in blocks of the
#: largest divisor of N up to AUTO_BLOCK (`SolverConfig.resolved`)
AUTO_RICCATI_N = 100
AUTO_BLOCK = 10

#: Sample period [s] at which the paper's weights (Table 2) are stated; used by cost_scaling="time".
PAPER_SAMPLE_PERIOD = 0.01

#: Named weight sets a1..a6. "paper" is Table 2 read literally; with it the CoM acceleration term
#: (a3 = 0.3) dominates and nominal walking barely moves (measured: 0.01 m/s after 8 s for a 0.4 m/s
#: reference, Herdt size). "tracking" raises the velocity weight and lowers the acceleration
#: weight so that nominal walking reaches the reference (0.398 m/s, 90 % within 0.3 s). "search" is
#: "tracking" with a6 = 30: a6 prices a step duration's distance from t_step, which only the step
#: search (`timing="search"`) sees (the other timings' plans do not depend on it). With 1e-4 the
#: search's walking terms take the shortest step even where nothing disturbs the gait; with 30 it
#: keeps the nominal 0.5 s there at the Herdt and the fine size (docs/results/search*).
WEIGHT_SETS = {
    "paper": (1e-2, 1e-2, 0.3, 1e-3, 1e-2, 1e-4),
    "tracking": (1e-2, 1.0, 1e-3, 1e-3, 1e-2, 1e-4),
    "search": (1e-2, 1.0, 1e-3, 1e-3, 1e-2, 30.0),
}


@jax.tree_util.register_static
@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """Static solver settings.

    Attributes:
        backend: "auto" (default: chosen from the horizon when an `MPCConfig` is built, `resolved`),
            "ipm" (Mehrotra interior point on the condensed QP), "riccati" (the same method on the
            stage-wise QP, O(N) per iteration: `flexjax.qp.riccati`; for long horizons and large
            batches) or "osqp" (jaxopt's OSQP, a reference).
        iterations: cap on the interior-point iterations (the loop stops earlier at convergence).
        tol: convergence tolerance on scaled residuals and complementarity.
        warm_start: in the closed loop (`flexjax.closed_loop`), start each solve from the previous
            plan advanced by one sample (`flexjax.mpc.advance_solution`) instead of the
            unconstrained minimiser. The same solutions (the polish makes them exact); fewer
            iterations. With backend "ipm", float64 plans only (its float32 plans solve in DCM
            coordinates and start cold); backend "riccati" passes the start in both dtypes.
        unroll: backend "riccati" only: stages per iteration of its stage recursions (`lax.scan`'s
            unroll). The same arithmetic and the same solutions; fewer loop iterations, each of
            which costs a kernel launch and a host sync on a GPU, for a longer compile.
        block: backend "riccati" only: stages merged into one before each solve (partial
            condensing, `flexjax.qp.stage_qp.blocked`); it must divide the horizon N. N / block
            sequential stages of block x 2 inputs: ~the arithmetic of block 1 at block 5-10 on the
            paper's size, a tenth of the sequential depth (for a GPU). The same solutions up to
            rounding. None (default): 1, or what "auto" chooses.
        A non-default unroll or block with a backend other than riccati is a ConfigError.
    """

    backend: str = "auto"
    iterations: int = 40
    tol: float = 1e-9
    warm_start: bool = False
    unroll: int = 1
    block: int | None = None

    def __post_init__(self):
        if self.backend not in SOLVERS + ("auto",):
            raise ConfigError(f"solver backend {self.backend!r} unknown; choose one of {SOLVERS + ('auto',)}")
        if self.backend == "osqp":
            import importlib.util

            if importlib.util.find_spec("jaxopt") is None:
                raise ConfigError("solver backend 'osqp' (a reference backend) needs jaxopt: pip install 'flexjax[osqp]'")
        if int(self.iterations) != self.iterations or self.iterations < 1:
            raise ConfigError(f"solver iterations must be a positive integer, got {self.iterations!r}")
        if not (0.0 < self.tol < 1.0):
            raise ConfigError(f"solver tol must lie in (0, 1), got {self.tol!r}")
        if not isinstance(self.warm_start, bool):
            raise ConfigError(f"solver warm_start must be True or False, got {self.warm_start!r}")
        for name in ("unroll", "block"):
            v = getattr(self, name)
            if (name == "unroll" or v is not None) and (
                    not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1):
                raise ConfigError(f"solver {name} must be a positive integer, got {v!r}")
        # the settings of the stage recursions: an error for another backend, which has none to set
        # (rather than a setting silently ignored); with "auto" they apply where it chooses riccati
        for name, default in (("unroll", 1), ("block", None)):
            if getattr(self, name) not in (default, 1) and self.backend not in ("riccati", "auto"):
                raise ConfigError(f"solver {name} applies to the riccati backend only (backend {self.backend!r})")

    def resolved(self, N: int) -> "SolverConfig":
        """The concrete solver for a horizon of N samples (what `MPCConfig` keeps).

        "auto" is "riccati" in blocks of the largest divisor of N up to `AUTO_BLOCK` from
        `AUTO_RICCATI_N` samples on, and "ipm" below: on one CPU core and on one H100 alike the dense
        interior point solves the Herdt size (N = 16) fastest, singly and batched, and the stage-wise
        form in blocks of 10 the paper size (N = 150) (docs/results.md, the solver benchmarks). An
        unroll or block given with "auto" overrides its choice where it chooses "riccati"; where it
        chooses "ipm" it is a ConfigError. `block` None becomes 1 for a named backend."""
        backend, block = self.backend, self.block
        if backend == "auto":
            backend = "riccati" if N >= AUTO_RICCATI_N else "ipm"
            if backend == "ipm" and (block not in (None, 1) or self.unroll != 1):
                raise ConfigError(f"solver block / unroll apply to the riccati backend only, which 'auto' does not choose "
                                  f"for a horizon of N = {N} (< {AUTO_RICCATI_N}): name backend='riccati'")
            if backend == "riccati" and block is None:
                block = max(b for b in range(1, AUTO_BLOCK + 1) if N % b == 0)
        return dataclasses.replace(self, backend=backend, block=1 if block is None else block)


@jax.tree_util.register_static
@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """Static configuration of the flexible MPC (hashable; changes shapes or control flow).

    Attributes:
        N: number of samples in the horizon.
        M: number of planned footholds (the paper uses M = 3).
        T: sample period [s]; the controller re-plans every T.
        ds_form: double-support CoP constraint: "rotated" (eq. 20, rotation fixed to the previous
            plan so the QP stays convex), "midpoint" (eq. 22), "coincide" (Fig. 6c) or "hull"
            (not the paper's: the convex hull of both feet's eq. 14 boxes, its slab 0.1 mm inset, with the foot
            line fixed as for "rotated"; the rotated box reaches outside the feet where they are
            diagonal, and the closed loop's plant realises no CoP outside this hull).
        objective: "walk" (eq. 12), "recover_one" (eq. 26, Fig. 7a) or "recover_multi" (Fig. 7b).
        timing: "variable" (the paper: the optimised step duration sets the next schedule),
            "fixed" (Herdt et al. 2010: step duration pinned to t_step) or "search" (every duration
            on the sample grid from t_step_min to t_step_max planned at once, the plan of lowest
            cost taken: `flexjax.step_search`) or "exact" (the duration from a convex QP in the next
            foothold and exp(omega T_step), exact for the LIP: `flexjax.dcm_timing`).
        discretisation: "exact" (matrix exponential, default) or "taylor" (the paper's eq. 3).
        cost_scaling: "time" scales per-sample terms by T / 0.01 s so that Table 2's weights mean the
            same at any sample period (identical to "sample" at T = 0.01 s); "sample" sums literally.
        solver: `SolverConfig`, kept resolved for N (`SolverConfig.resolved`: "auto" chooses the
            backend and block).
        swing_choice: with timing "search" only: while both feet are on the ground (the double support
            at a step's start), also plan every duration with the other foot stepping, and take the
            best of both (`flexjax.step_search`). The feet then need not alternate.
        landing: when the closed loop's swing foot lands (`flexjax.closed_loop`). "sample": at the end
            of the sample its planned duration rounds to. "exact" (timings "variable" and "fixed", the
            exact LIP plant): at the planned duration itself, inside its sample, so that a step lasts
            what was planned and landing times are differentiable (in the plan, t_step, t_step_min
            and t_step_max).
    """

    N: int = 16
    M: int = 3
    T: float = 0.1
    ds_form: str = "rotated"
    objective: str = "walk"
    timing: str = "variable"
    discretisation: str = "exact"
    cost_scaling: str = "time"
    solver: SolverConfig = SolverConfig()
    swing_choice: bool = False
    landing: str = "sample"

    def __post_init__(self):
        for name, value, allowed in (
            ("ds_form", self.ds_form, DS_FORMS),
            ("objective", self.objective, OBJECTIVES),
            ("timing", self.timing, TIMINGS),
            ("discretisation", self.discretisation, DISCRETISATIONS),
            ("cost_scaling", self.cost_scaling, COST_SCALINGS),
            ("landing", self.landing, LANDINGS),
        ):
            if value not in allowed:
                raise ConfigError(f"{name}={value!r} unknown; choose one of {allowed}")
        if not isinstance(self.N, int) or self.N < 2:
            raise ConfigError(f"horizon N must be an integer >= 2, got {self.N!r}")
        if not isinstance(self.M, int) or self.M < 1:
            raise ConfigError(f"number of planned steps M must be an integer >= 1, got {self.M!r}")
        if not (isinstance(self.T, (int, float)) and math.isfinite(self.T) and self.T > 0):
            raise ConfigError(f"sample period T must be a positive finite number of seconds, got {self.T!r}")
        if self.swing_choice is not False and (self.swing_choice is not True or self.timing != "search"):
            raise ConfigError(f"swing_choice must be True or False and needs timing 'search', got "
                              f"swing_choice={self.swing_choice!r} with timing {self.timing!r}")
        if self.landing == "exact" and self.timing not in ("variable", "fixed"):
            raise ConfigError(f"landing 'exact' needs timing 'variable' or 'fixed' (a duration that is not on the "
                              f"sample grid), got timing {self.timing!r}, whose durations are whole samples")
        object.__setattr__(self, "solver", self.solver.resolved(self.N))
        if self.N % self.solver.block:
            raise ConfigError(f"solver block {self.solver.block} must divide the horizon N = {self.N} "
                              f"(stages merged into blocks of equal length)")

    # -- sizes ---------------------------------------------------------------------------------
    @property
    def n_axis(self) -> int:
        """Decision variables per axis: N CoP changes, M footholds, 1 step duration (eq. 13)."""
        return self.N + self.M + 1

    @property
    def n_var(self) -> int:
        """Size of the decision vector [u_x, x_f, T_x, u_y, y_f, T_y] (eq. 13)."""
        return 2 * self.n_axis

    def replace(self, **kw) -> "MPCConfig":
        return dataclasses.replace(self, **kw)

    @classmethod
    def herdt(cls, **kw) -> "MPCConfig":
        """Herdt et al. 2010 problem size: T = 0.1 s, N = 16 (1.6 s horizon)."""
        return cls(N=16, T=0.1, **kw)

    @classmethod
    def fine(cls, **kw) -> "MPCConfig":
        """Between the two: T = 0.05 s, N = 32 (the Herdt horizon of 1.6 s, step timing on a
        0.05 s grid instead of 0.1 s)."""
        return cls(N=32, T=0.05, **kw)

    @classmethod
    def paper(cls, **kw) -> "MPCConfig":
        """The paper's size (Table 2): T = 0.01 s, a horizon of M = 3 steps of 0.5 s (N = 150)."""
        return cls(N=150, T=0.01, **kw)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Numbers of the MPC (pytree leaves: batchable, differentiable). Defaults are Table 2.

    All fields are float arrays; lengths in [m], times in [s], velocities in [m/s].

    Attributes:
        weights: (6,) a1..a6 of eq. (12): CoM position, velocity, acceleration, CoP change,
            foothold, step duration.
        v_ref: (2,) reference CoM velocity (x, y) [m/s].
        omega2: omega^2 = g / z_c [1/s^2] (eq. 1).
        t_step: nominal step duration [s] (T_step^target of eq. 12).
        t_double: double-support duration at the start of each step [s].
        t_step_min: minimum step duration [s] (a real robot's swing-time limit).
        t_step_max: maximum step duration [s] (upper bound on T_step).
        step_max: (2,) maximum step length Delta_dx, Delta_dy [m] (eq. 23, 25).
        lateral_min: minimum lateral foot spacing Delta_min_y [m] (eq. 24).
        step_width: lateral step-width reference d [m] (references after eq. 12).
        cop_margins: (4,) single-support CoP margins Delta_1..Delta_4 [m] (eq. 14): x behind,
            x ahead, y right (-y), y left (+y) of the stance foot.
        ds_rotated: (2,) rotated double-support margins (perpendicular to the foot line,
            beyond each foot along it) [m] (eq. 17).
        ds_midpoint: (2,) midpoint double-support box half-widths Delta_x, Delta_y [m] (eq. 22).
    """

    weights: jax.Array = dataclasses.field(
        default_factory=lambda: np.array([1e-2, 1e-2, 0.3, 1e-3, 1e-2, 1e-4])
    )
    v_ref: jax.Array = dataclasses.field(default_factory=lambda: np.array([0.5, 0.1]))
    omega2: jax.Array = dataclasses.field(default_factory=lambda: np.array(9.81))
    t_step: jax.Array = dataclasses.field(default_factory=lambda: np.array(0.5))
    t_double: jax.Array = dataclasses.field(default_factory=lambda: np.array(0.1))
    t_step_min: jax.Array = dataclasses.field(default_factory=lambda: np.array(0.3))
    t_step_max: jax.Array = dataclasses.field(default_factory=lambda: np.array(1.0))
    step_max: jax.Array = dataclasses.field(default_factory=lambda: np.array([0.3, 0.3]))
    lateral_min: jax.Array = dataclasses.field(default_factory=lambda: np.array(0.2))
    step_width: jax.Array = dataclasses.field(default_factory=lambda: np.array(0.2))
    cop_margins: jax.Array = dataclasses.field(
        default_factory=lambda: np.array([0.06, 0.06, 0.04, 0.04])
    )
    ds_rotated: jax.Array = dataclasses.field(default_factory=lambda: np.array([0.06, 0.04]))
    ds_midpoint: jax.Array = dataclasses.field(default_factory=lambda: np.array([0.06, 0.04]))

    def replace(self, **kw) -> "Params":
        return dataclasses.replace(self, **kw)

    @classmethod
    def with_weights(cls, name_or_values, **kw) -> "Params":
        """Params with a named weight set from `WEIGHT_SETS` ("paper", "tracking") or 6 values."""
        if isinstance(name_or_values, str):
            if name_or_values not in WEIGHT_SETS:
                raise ParamsError(f"weight set {name_or_values!r} unknown; choose one of {sorted(WEIGHT_SETS)}")
            name_or_values = WEIGHT_SETS[name_or_values]
        return cls(weights=np.asarray(name_or_values, dtype=float), **kw)

    def astype(self, dtype) -> "Params":
        """All leaves as `dtype` JAX arrays."""
        return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), self)

    @property
    def omega(self):
        return jnp.sqrt(self.omega2)

    def to_dict(self) -> dict:
        return {f.name: np.asarray(getattr(self, f.name)).tolist() for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "Params":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ParamsError(f"unknown parameter(s) {sorted(unknown)}; valid names are {sorted(names)}")
        return cls(**{k: np.asarray(v, dtype=float) for k, v in d.items()})


PARAM_SHAPES = {
    "weights": (6,),
    "v_ref": (2,),
    "omega2": (),
    "t_step": (),
    "t_double": (),
    "t_step_min": (),
    "t_step_max": (),
    "step_max": (2,),
    "lateral_min": (),
    "step_width": (),
    "cop_margins": (4,),
    "ds_rotated": (2,),
    "ds_midpoint": (2,),
}


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def params_batch_shape(params: Params) -> tuple:
    """The common leading batch shape of `params`' fields (() if none is batched).

    Each field must have its `PARAM_SHAPES` shape, optionally after leading batch dimensions;
    the batched fields must share one batch shape, unbatched fields broadcast against it
    (`broadcast_params`). Raises `ParamsError` naming the offending field otherwise."""
    if not isinstance(params, Params):
        raise ParamsError(f"params must be a flexjax.Params, got {type(params).__name__}")
    batch_shape, first = (), None
    for name, b in _field_batch_shapes(params).items():
        if b == ():
            continue
        if first is None:
            batch_shape, first = b, name
        elif b != batch_shape:
            raise ParamsError(f"params.{name} has batch shape {b}, params.{first} has {batch_shape}")
    return batch_shape


def _field_batch_shapes(params: Params) -> dict:
    """{field: its leading batch shape}, each field checked to end in its `PARAM_SHAPES` shape."""
    out = {}
    for name, shape in PARAM_SHAPES.items():
        s = tuple(np.shape(getattr(params, name)))
        if len(s) < len(shape) or s[len(s) - len(shape):] != shape:
            raise ParamsError(f"params.{name} must have shape {shape} (plus batch dims), got {s}")
        out[name] = s[: len(s) - len(shape)]
    return out


def broadcast_params(params: Params, batch_shape: tuple) -> Params:
    """`params` with every field broadcast to batch_shape + its `PARAM_SHAPES` shape (numpy arrays)."""
    return Params(**{name: np.broadcast_to(np.asarray(getattr(params, name)), tuple(batch_shape) + shape)
                     for name, shape in PARAM_SHAPES.items()})


def step_samples(params: Params, T: float, xp=jnp):
    """Integer sample counts at period T [s]: (nominal step, double support, minimum step, maximum
    step). The nominal and double-support durations round to the nearest sample; the limits round
    inwards (minimum up, maximum down), so the sampled closed loop never steps faster than
    t_step_min, which `flexjax.capture`'s limit assumes, nor slower than t_step_max. `xp`: jnp (under
    a trace) or np."""
    ratio = lambda x: xp.asarray(x) / T
    nearest = lambda x: xp.round(ratio(x)).astype(xp.int32)
    # a duration within 1e-3 samples of a whole number is that number: 0.3 / 0.1 = 2.9999999999999996 in
    # float64, and in float32 0.3 / 0.01 comes out about 1e-6 above 30 (1e-9 is below float32's resolution)
    eps = 1e-3
    return (nearest(params.t_step), nearest(params.t_double),
            xp.ceil(ratio(params.t_step_min) - eps).astype(xp.int32), xp.floor(ratio(params.t_step_max) + eps).astype(xp.int32))


#: Largest omega * block * T of a float32 blocked Riccati solve (`validate_params`): measured accurate.
FLOAT32_BLOCK_SPAN = 1.26  # blocks of 4 at T = 0.1 s with g / z_c = 9.81: 1.253


def validate_params(params: Params, config: MPCConfig, *, batch_ndim: int | None = None) -> None:
    """Check shapes and values of `params` against `config` before anything is compiled.

    Shapes must be `PARAM_SHAPES` with an optional common leading batch shape. Values are checked
    where concrete: under a JAX trace (e.g. `jax.grad` with respect to the weights) the checks that
    involve a traced field are skipped and the others still run. Raises `ParamsError` with the
    offending field.
    """
    if not isinstance(params, Params):
        raise ParamsError(f"params must be a flexjax.Params, got {type(params).__name__}")
    if not isinstance(config, MPCConfig):
        raise ConfigError(f"config must be a flexjax.MPCConfig, got {type(config).__name__}")
    params_batch_shape(params)
    if batch_ndim is not None:
        for name, b in _field_batch_shapes(params).items():
            if len(b) != batch_ndim:
                raise ParamsError(f"params.{name} has batch shape {b}, expected {batch_ndim} batch dim(s)")
    p = {n: np.asarray(getattr(params, n), dtype=float) for n in PARAM_SHAPES if _is_concrete(getattr(params, n))}
    for name, a in p.items():
        if not np.all(np.isfinite(a)):
            raise ParamsError(f"params.{name} contains NaN or inf: {a}")
    checks = [  # (fields, check, message)
        (("weights",), lambda: np.all(p["weights"] >= 0), "weights a1..a6 must be non-negative"),
        (("weights",), lambda: np.all(p["weights"][..., 3:6] > 0),
         "weights a4, a5, a6 must be positive (they make the QP strictly convex)"),
        (("omega2",), lambda: np.all(p["omega2"] > 0), "omega2 = g / z_c must be positive"),
        (("t_step",), lambda: np.all(p["t_step"] > 0), "t_step must be positive"),
        (("t_double",), lambda: np.all(p["t_double"] >= 0), "t_double must be non-negative"),
        (("t_step_min", "t_double"), lambda: np.all(p["t_step_min"] > p["t_double"]),
         "t_step_min must exceed t_double (a step needs a single-support phase)"),
        (("t_step_min", "t_step"), lambda: np.all(p["t_step_min"] <= p["t_step"]),
         "t_step_min must not exceed the nominal t_step"),
        (("t_step_max", "t_step"), lambda: np.all(p["t_step_max"] >= p["t_step"]),
         "t_step_max must be at least the nominal t_step"),
        (("step_max",), lambda: np.all(p["step_max"] > 0), "step_max (Delta_dx, Delta_dy) must be positive"),
        (("lateral_min",), lambda: np.all(p["lateral_min"] >= 0), "lateral_min must be non-negative"),
        (("lateral_min", "step_max"), lambda: np.all(p["lateral_min"] <= p["step_max"][..., 1]),
         "contradictory limits: lateral_min (minimum lateral spacing, eq. 24) exceeds the maximum lateral step step_max[1] (eq. 23)"),
        (("cop_margins",), lambda: np.all(p["cop_margins"] >= 0), "cop_margins must be non-negative"),
        (("ds_rotated",), lambda: np.all(p["ds_rotated"] >= 0), "ds_rotated margins must be non-negative"),
        (("ds_midpoint",), lambda: np.all(p["ds_midpoint"] >= 0), "ds_midpoint margins must be non-negative"),
    ]
    for fields, ok, msg in checks:
        if all(f in p for f in fields) and not ok():
            raise ParamsError(msg)
    T = config.T
    timing = ("t_step", "t_double", "t_step_min", "t_step_max")
    # sample counts of the concrete timing fields (a traced one's count is the default's, and unused)
    n_step, n_ds, n_min, n_max = step_samples(Params(**{f: p[f] for f in timing if f in p}), T, np)
    if all(f in p for f in timing):
        if np.any((p["t_double"] > 0) & (n_ds < 1)):
            raise ParamsError(
                f"at T = {T} s the double support ({p['t_double']} s) rounds to no sample: the double-support "
                f"CoP forms would vanish (use t_double = 0 for none, or at least T / 2)"
            )
        if np.any(n_min <= n_ds):
            raise ParamsError(
                f"at T = {T} s the minimum step ({p['t_step_min']} s) leaves no single-support sample after "
                f"the double support ({p['t_double']} s)"
            )
        if np.any((n_step < n_min) | (n_step > n_max)):
            raise ParamsError(
                f"at T = {T} s the nominal step ({p['t_step']} s, {n_step} samples) lies outside t_step_min "
                f"({p['t_step_min']} s, rounded up to {n_min} samples) .. t_step_max ({p['t_step_max']} s, rounded "
                f"down to {n_max} samples): the sampled loop cannot keep both"
            )
    block = config.solver.block
    if block > 1 and "omega2" in p and jnp.result_type(params.omega2) == jnp.float32:
        # float32 with stages merged into blocks: a block's transition spans e^{omega block T}, and
        # float32 solutions lose accuracy with it. Measured (24 Herdt-size states, float32 against
        # float64): omega block T = 1.253 (blocks of 4 at T = 0.1 s) within 5.8e-5, the paper size's
        # blocks of 10 (0.31) within 3.3e-6; 2.5 (blocks of 8) up to 1.7e-2 off and 5.0 up to 0.5 off,
        # every solve SOLVED (the KKT error cannot tell). Refused above what was measured accurate.
        span = float(np.max(np.sqrt(p["omega2"]))) * block * T
        if span > FLOAT32_BLOCK_SPAN * (1 + 1e-9):
            raise ConfigError(
                f"float32 with solver block {block} at T = {T} s spans omega * block * T = {span:.3g} > "
                f"{FLOAT32_BLOCK_SPAN} per block, where float32 solutions were measured up to 1e-2 off: use "
                f"a block of at most {int(FLOAT32_BLOCK_SPAN / (float(np.max(np.sqrt(p['omega2']))) * T))}, or float64")
    if config.timing == "search" and "t_step_max" in p and np.any(p["t_step_max"] > SEARCH_MAX_STEP_S * (1 + 1e-9)):
        raise ParamsError(f"timing 'search' plans step durations up to {SEARCH_MAX_STEP_S} s: t_step_max "
                          f"{np.max(p['t_step_max'])} s is longer")
    if "t_step" in p and np.any(config.N < config.M * n_step):
        raise ConfigError(
            f"horizon too short: N*T = {config.N * T:.3g} s cannot hold M = {config.M} steps of "
            f"t_step = {np.max(p['t_step'])} s; use N >= {int(np.max(config.M * n_step))}"
        )
