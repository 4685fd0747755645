"""What names a sweep: `SweepSpec` (its options, validated before any compilation, and the key that
its stored results are filed under), the methods it compares (`METHODS`) and the plants it runs on
(`PLANTS`). `flexjax.sweep.run_sweep` runs one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers

import jax
import jax.numpy as jnp
import numpy as np

from flexjax import recovery, scenarios, trials
from flexjax.config import LANDINGS, WEIGHT_SETS, MPCConfig, Params, SolverConfig, validate_params
from flexjax.exceptions import ConfigError
from flexjax.gait import GaitState, initial_state
from flexjax.plants import LIPPlant
from flexjax.search import checked_refine_width, full_width


#: The sweep's methods: the `MPCConfig` fields each sets (its step decisions).
METHODS = {"variable": {"timing": "variable"}, "fixed": {"timing": "fixed"}, "search": {"timing": "search"},
           "search_swing": {"timing": "search", "swing_choice": True}, "exact": {"timing": "exact"}}


def _biped():
    from sims.plant import BipedPlant  # mujoco is imported only for sweeps on the biped

    return BipedPlant()


PLANTS = {"lip": LIPPlant, "mjx": _biped}
ALGORITHM_VERSION = 12  # part of the chunk key: a new version whenever the search, the QP, the plant, the fall
# test or the limits compute something else, so chunks computed by another version are never reused (the key also
# holds the resolved Params, MPCConfigs and initial states, `SweepSpec._resolved`, and a plant other than the LIP's
# own `version`, so a change to the biped leaves the LIP sweeps' keys alone)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """Everything that determines a sweep's table (its hash names the resumable chunk files).

    Attributes:
        directions_deg: push directions [deg] (90 = +x, 0 = -y).
        methods: timing modes to compare ("variable": the paper; "fixed": Herdt et al. 2010; "search":
            `flexjax.step_search`; "search_swing": the same with the choice of the swing foot;
            "exact": `flexjax.dcm_timing`).
        size: "herdt" (T = 0.1 s, N = 16), "fine" (T = 0.05 s, N = 32) or "paper" (T = 0.01 s, N = 150).
        weights: 6 weights a1..a6.
        settings: optional K named weight settings ((name, (a1, .., a6)), ...) swept together in one
            batched run instead of `weights`: the table gets a `setting` column and one row per
            method, setting and direction (the same numbers as K separate sweeps). Part of the key
            only when given.
        v_ref: (2,) walking velocity reference [m/s] (the paper's Fig. 12 uses 0.4 m/s forward).
        ds_form: the planner's double-support form (default "hull", the feet's convex hull; see
            `MPCConfig.ds_form`).
        resolution_mps, v_max_mps: search resolution and upper end [m/s].
        window_s, tol_mps, push_step, push_at_s: `RecoveryCriteria` (push_at_s: the push this long
            after its step starts [s], a whole number of samples; part of the key unless 0).
        chunk_size: directions per chunk file.
        dtype: "float64" or "float32".
        warm_start: `SolverConfig.warm_start` in every closed loop (same table, fewer iterations;
            part of the key all the same, so chunks are never mixed across the two).
        backend: `SolverConfig.backend`, "auto" (default: "riccati" at the paper's size, else "ipm";
            stored as what it chooses, `SolverConfig.resolved`), "ipm" (condensed) or "riccati"
            (stage-wise, float64 or float32; the same QPs, much faster at the paper's size). Part of
            the key unless "ipm".
        refine_width: halvings per refinement round of `max_recoverable_push` (1: bisection, the
            cheapest on a CPU; `full_width`: one round, for a GPU). Widths beyond `full_width` are
            stored as it (the same search). Part of the key unless 1.
        unroll: the riccati backend's `SolverConfig.unroll` (stages per scan iteration: the same
            solutions up to rounding). Part of the key unless 1.
        block: the riccati backend's `SolverConfig.block` (stages merged into one before each
            solve; must divide the size's horizon N; None: 1, or what "auto" chooses). The same table
            up to rounding; part of the key unless 1.
        slots: closed loops in flight at once per round (`max_recoverable_push`; None: a third of
            the round's trials). The same table up to rounding; part of the key unless None.
        plant: "lip" (the exact LIP) or "mjx" (the 12-DoF biped of `sims`, MuJoCo MJX). Part of the
            key unless "lip".
        landing: `MPCConfig.landing`: "sample" (default) or "exact" (methods "variable" and "fixed",
            the LIP plant: the foot lands at the planned duration inside its sample). Part of the key
            unless "sample".
    """

    directions_deg: tuple = tuple(float(d) for d in range(0, 181, 10))
    methods: tuple = ("variable", "fixed")
    size: str = "herdt"
    weights: tuple = WEIGHT_SETS["tracking"]
    settings: tuple = ()
    v_ref: tuple = (0.4, 0.0)
    ds_form: str = "hull"
    resolution_mps: float = 0.01
    v_max_mps: float = 1.5
    window_s: float = 6.0
    tol_mps: float = 0.05
    push_step: int = 4
    push_at_s: float = 0.0
    chunk_size: int = 64
    dtype: str = "float64"
    warm_start: bool = False
    backend: str = "auto"
    refine_width: int = 1
    unroll: int = 1
    block: int | None = None
    slots: int | None = None
    plant: str = "lip"
    landing: str = "sample"

    def __post_init__(self):
        self._normalise()
        if not self.methods:
            raise ConfigError("no methods")
        if len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"methods repeat: {self.methods} (each would be swept, and tabled, twice)")
        for m in self.methods:
            if m not in METHODS:
                raise ConfigError(f"method {m!r} unknown; choose from {sorted(METHODS)}")
        if self.plant not in PLANTS:
            raise ConfigError(f"plant {self.plant!r} unknown; choose from {sorted(PLANTS)}")
        if self.plant != "lip" and any(METHODS[m].get("swing_choice") for m in self.methods):
            raise ConfigError("the swing choice (method search_swing) runs on the LIP only: the biped's walker "
                              "swings the foot that alternation gives it")
        if self.landing not in LANDINGS:
            raise ConfigError(f"landing {self.landing!r} unknown; choose one of {LANDINGS}")
        if self.landing == "exact" and (self.plant != "lip" or set(self.methods) - {"variable", "fixed"}):
            raise ConfigError(f"landing 'exact' applies to the methods variable and fixed on the LIP plant, got methods "
                              f"{self.methods} on plant {self.plant!r}")
        if self.size not in scenarios.SIZES:
            raise ConfigError(f"size {self.size!r} unknown; choose one of {sorted(scenarios.SIZES)}")
        for w in (self.weights, *(w for _, w in self.settings)):
            if len(w) != 6 or not all(math.isfinite(x) and x >= 0 for x in w):
                raise ConfigError(f"weights must be 6 finite non-negative numbers, got {w}")
        names = [n for n, _ in self.settings]
        if len(set(names)) != len(names) or not all(isinstance(n, str) and n for n in names):
            raise ConfigError(f"weight settings need distinct non-empty names, got {names}")
        if len(self.v_ref) != 2 or not all(math.isfinite(v) for v in self.v_ref):
            raise ConfigError(f"v_ref must be 2 finite numbers [m/s], got {self.v_ref}")
        if not self.directions_deg:
            raise ConfigError("no push directions")
        if not all(math.isfinite(d) for d in self.directions_deg):
            raise ConfigError(f"push directions must be finite, got {self.directions_deg}")
        if self.chunk_size < 1:
            raise ConfigError("chunk_size must be >= 1")
        self.criteria()  # validates window_s, tol_mps, push_step and push_at_s
        if self.dtype not in ("float64", "float32"):
            raise ConfigError(f"dtype must be float64 or float32, got {self.dtype!r}")
        if not isinstance(self.warm_start, bool):
            raise ConfigError(f"warm_start must be True or False, got {self.warm_start!r}")
        if self.backend not in ("auto", "ipm", "riccati"):
            raise ConfigError(f"backend must be 'auto', 'ipm' or 'riccati', got {self.backend!r}")
        chosen = SolverConfig(backend=self.backend, unroll=self.unroll, block=self.block).resolved(
            scenarios.SIZES[self.size]().N)  # validates unroll and block (riccati only)
        object.__setattr__(self, "backend", chosen.backend)
        object.__setattr__(self, "block", chosen.block)
        solver = self.solver()
        scenarios.SIZES[self.size](solver=solver)  # and block against the size's horizon N
        trials.slot_count(1, self.slots)  # validates it
        object.__setattr__(self, "refine_width", min(checked_refine_width(self.refine_width),
                                                     full_width(self.resolution_mps, self.v_max_mps)))  # validates both
        for m in self.methods:  # the values of the weights, the limits (before anything is written or compiled)
            validate_params(self.params().replace(weights=self.row_weights()), self.config(m))
            recovery.window_samples(self.config(m), self.criteria())  # and the window against T
            recovery.push_sample(self.config(m), self.criteria(), float(self.params().t_step))  # and the push time

    def _normalise(self):
        """Numbers as the plain Python types the key hashes: 0 and 0.0, or np.float64(1) and 1.0,
        give the same key (and JSON can store them); an integer field that is not integral, or a
        number field that is not a number, is a ConfigError."""
        def real(name, v):
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise ConfigError(f"{name} must be a number, got {v!r}")
            return float(v)

        def integer(name, v):
            if isinstance(v, bool) or not isinstance(v, numbers.Integral):
                raise ConfigError(f"{name} must be an integer, got {v!r}")
            return int(v)

        def reals(name, v):
            if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
                raise ConfigError(f"{name} must be a sequence of numbers, got {v!r}")
            return tuple(real(name, x) for x in v)

        if isinstance(self.methods, str) or not hasattr(self.methods, "__iter__"):
            raise ConfigError(f"methods must be a sequence of names, got {self.methods!r}")
        if isinstance(self.settings, (str, bytes)) or not hasattr(self.settings, "__iter__") or not all(
                isinstance(s, (tuple, list)) and len(s) == 2 for s in self.settings):
            raise ConfigError(f"settings must be a sequence of (name, 6 weights) pairs, got {self.settings!r}")
        norm = {"methods": tuple(self.methods), "directions_deg": reals("directions_deg", self.directions_deg),
                "weights": reals("weights", self.weights), "v_ref": reals("v_ref", self.v_ref),
                "settings": tuple((n, reals(f"setting {n!r}", w)) for n, w in self.settings),
                **{n: real(n, getattr(self, n)) for n in ("resolution_mps", "v_max_mps", "window_s", "tol_mps",
                                                          "push_at_s")},
                **{n: integer(n, getattr(self, n)) for n in ("push_step", "chunk_size")},
                "slots": None if self.slots is None else integer("slots", self.slots)}
        for name, value in norm.items():
            object.__setattr__(self, name, value)

    def key(self) -> str:
        spec = dataclasses.asdict(self)
        if spec["backend"] == "ipm":
            del spec["backend"]
        if spec["settings"]:
            del spec["weights"]  # unused
        for name, default in (("refine_width", 1), ("unroll", 1), ("block", 1),
                              ("slots", None), ("settings", []), ("plant", "lip"), ("push_at_s", 0.0),
                              ("landing", "sample")):
            if spec[name] == default:
                del spec[name]
        key = {"spec": spec, "resolved": self._resolved(), "algorithm": ALGORITHM_VERSION}
        if self.plant != "lip":
            key["plant_version"] = self.plant_model().version
        blob = json.dumps(key, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def _resolved(self) -> dict:
        """What the spec's names stand for: the `Params`, each method's `MPCConfig` and initial state
        (so results computed under other defaults are never reused) and,
        for float32, whether the process runs 64-bit JAX (float32 arrays, but some host-side and
        promoted arithmetic differs: chunks of the two are not mixed)."""
        out = {"params": self.params().to_dict()}
        for m in self.methods:
            config = self.config(m)
            init = self.init(config)
            cfg = dataclasses.asdict(config)
            if cfg["landing"] == "sample":
                del cfg["landing"]  # the default keys a sweep as it did without the option
            out[m] = {"config": cfg,
                      "init": {f.name: np.asarray(getattr(init, f.name)).tolist() for f in dataclasses.fields(init)}}
        if self.dtype == "float32":
            out["x64"] = bool(jax.config.jax_enable_x64)
        return out

    def setting_names(self) -> tuple:
        """The names of the weight settings swept ("" for the single setting `weights`)."""
        return tuple(n for n, _ in self.settings) or ("",)

    def row_weights(self) -> np.ndarray:
        """(K D, 6) the weights of every table row of a method: setting-major, then direction."""
        ws = [w for _, w in self.settings] or [self.weights]
        return np.repeat(np.asarray(ws, float), len(self.directions_deg), axis=0)

    def row_directions(self) -> np.ndarray:
        """(K D,) the push direction [deg] of every row (`row_weights`' order)."""
        return np.tile(np.asarray(self.directions_deg, float), len(self.setting_names()))

    def solver(self) -> SolverConfig:
        return SolverConfig(backend=self.backend, warm_start=self.warm_start, unroll=self.unroll,
                            block=self.block)

    def config(self, method: str) -> MPCConfig:
        return scenarios.SIZES[self.size](**METHODS[method], ds_form=self.ds_form, objective="walk",
                                          solver=self.solver(), landing=self.landing)

    def params(self) -> Params:
        """The sweep's `Params` (unbatched), in its dtype."""
        p = Params(weights=np.asarray(self.weights, float), v_ref=np.asarray(self.v_ref, float))
        return p.astype(jnp.float32) if self.dtype == "float32" else p

    def plant_model(self):
        """The closed loop's plant object (static): `LIPPlant()` or `sims.plant.BipedPlant()`."""
        return PLANTS[self.plant]()

    def criteria(self) -> recovery.RecoveryCriteria:
        return recovery.RecoveryCriteria(window_s=self.window_s, tol_mps=self.tol_mps, push_step=self.push_step,
                                         push_at_s=self.push_at_s)

    def init(self, config: MPCConfig) -> GaitState:
        p = self.params()
        return initial_state(p, config, com_vel=(0.0, 0.0), dtype=jnp.dtype(self.dtype))
