"""Configuration -> controller: the one place a flat configuration becomes (model, cost, solver, params).

Used by the tuner's evaluator, :func:`jmpc.load_controller`, ``jmpc control`` and ``jmpc evaluate``.
A :class:`Pipeline` holds the static parts (functions; :attr:`Pipeline.key` identifies the compiled
program) and builds the traced :class:`~jmpc.optim.base.ProblemParams` of a task from fitted model
parameters (:meth:`Pipeline.params`).

Example::

    pipe = build_pipeline({"model": "mlp", "mlp:...": ..., "objective": "quad", ..., "optimizer": "ilqr",
                           "ilqr:horizon": 20}, bm.system)
    mp = pipe.model.fit(train, keys.fit)
    ro = jmpc.sim.closed_loop(bm.plant.step, bm.plant.params, pipe.controller, pipe.params(mp, bm.task), x0, 200, k)
"""
from __future__ import annotations

from typing import Any, Mapping, NamedTuple, Sequence

import jax

from jmpc.control import mpc, mpc_params
from jmpc.costs.base import TaskTransformer
from jmpc.errors import JmpcError
from jmpc.optim.base import ProblemParams, Solver
from jmpc.sysid.base import Model
from jmpc.tune import _catalog
from jmpc.tune._space import CLASS_KEYS, check_compatible, config_space, plain, split_config
from jmpc.types import Controller, PRNGKey, System, Task


class KeySchedule(NamedTuple):
    """The tuner's PRNG keys, each derived from the seed once (``fold_in(key(seed), i)``)."""

    split: PRNGKey       # D_I / D_H split of the dataset (i = 0)
    fit: PRNGKey         # every configuration's SysID fit (1)
    rollout: PRNGKey     # closed-loop evaluation: stochastic solvers, per member / x0 (2)
    surrogate: PRNGKey   # the surrogate (ensemble) fit (3)


def key_schedule(seed: int) -> KeySchedule:
    """The :class:`KeySchedule` of a tuner seed."""
    base = jax.random.key(int(seed))
    return KeySchedule(*(jax.random.fold_in(base, i) for i in range(4)))


def build_model(name: str, config: Mapping, system: System) -> Model:
    """The catalog's model ``name`` built from its own (unprefixed) hyperparameters."""
    return _catalog.get("model", name).build(dict(config), system)


class Pipeline(NamedTuple):
    """One configuration, built: static functions and the solver's traced numbers."""

    model: Model
    transformer: TaskTransformer
    solver: Solver
    solver_params: Any
    controller: Controller

    @property
    def key(self) -> tuple:
        """Identifies the compiled closed loop: equal keys share one program (functions compare by identity)."""
        return self.model._replace(fit=None, hyper=None), self.transformer.cost, self.solver

    def params(self, model_params, task: Task, stats=None) -> ProblemParams:
        """The traced controller parameters for ``task`` (``stats``: ``Dataset.statistics()``)."""
        return mpc_params(model_params, self.transformer.params(task, stats), task, self.solver_params)


def build_pipeline(config: Mapping, system: System, model: Model | None = None) -> Pipeline:
    """Build the controller of a flat configuration (thesis Alg. 4.1 lines 7-9), without fitting.

    Args:
      config: flat configuration (``model``/``objective``/``optimizer`` classes and their prefixed
        hyperparameters).
      system: the System.
      model: a fixed model (decoupled tuning's phase 2, a known plant): the configuration's model
        part is then ignored.
    Raises:
      JmpcError: an unknown class, or a model/objective the optimizer cannot use.
    """
    parts = split_config(config)
    for kind in CLASS_KEYS[1:] if model is not None else CLASS_KEYS:
        if kind not in parts:
            raise JmpcError(f"configuration has no {kind!r} class")
    if model is None:
        model = build_model(*parts["model"], system)
    oname, ocfg = parts["objective"]
    transformer = _catalog.get("objective", oname).build(ocfg, system)
    sname, scfg = parts["optimizer"]
    solver, solver_params = _catalog.get("optimizer", sname).build(scfg, system)
    check_compatible(model.traits, transformer.cost.traits, solver.requirements, model.name, sname)
    return Pipeline(model, transformer, solver, solver_params, mpc(model, transformer.cost, solver))


def structure_key(config: Mapping) -> tuple:
    """The static structure a configuration declares: classes and their ``Component.static`` values.

    Configurations with equal keys build the same functions (the component contract), so the
    backends send them to one worker as one job and the evaluator compiles them once. A size with
    a declared (nonzero) maximum is traced data: only its maximum counts. A component that builds
    another class's program (:attr:`Component.program_as`) takes that class's key.
    """
    out = []
    for kind, (name, cfg) in sorted(split_config(config).items()):
        comp = _catalog.get(kind, name)
        if comp.program_as is not None and cfg.get(comp.program_as[0]):
            name = comp.program_as[1]
            comp, cfg = _catalog.get(kind, name), {}
        static = [h for h in comp.static if not _padded(h, cfg, getattr(comp, "padded_by", None))]
        out.append((kind, str(name), tuple((h, cfg.get(h)) for h in static)))
    return tuple(out)


def deploy_config(config: Mapping) -> dict:
    """The configuration a deployed controller is built from: the objective's and optimizer's
    padded maxima dropped, so its solver runs at the tuned sizes.

    Padding buys one compiled program for a tuning run's many sizes, and a padded step, sample or
    iteration costs what a real one does. A single controller needs only its own sizes, and its
    plans are the padded ones (``tests/optim/test_padded_horizon.py``). The model's maxima stay,
    because its fitted parameters have the padded shapes.
    """
    out = dict(config)
    for kind in ("objective", "optimizer"):
        name = config.get(kind)
        if name is not None:
            for k in [k for k in out if k.startswith(f"{name}:") and k.endswith("_max")]:
                del out[k]
    return out


def fixed_structure_config(config: Mapping) -> dict:
    """The configuration a run over one fixed structure evaluates (the focus phase): the
    objective's and optimizer's padded maxima dropped (:func:`deploy_config`: the same plans), and
    the model's replaced by its unpadded equivalent where its component declares one
    (:attr:`~jmpc.types.Component.unpadded`: the same fit, to rounding). The padding bought one
    program for many sizes; with the sizes fixed it only costs run time."""
    out = deploy_config(config)
    name = config.get("model")
    comp = _catalog.get("model", name) if name is not None else None
    if comp is not None and comp.unpadded is not None:
        pre = f"{name}:"
        own = {k[len(pre):]: v for k, v in out.items() if k.startswith(pre)}
        out = {**{k: v for k, v in out.items() if not k.startswith(pre)},
               **{pre + k: v for k, v in comp.unpadded(own).items()}}
    return out


def _padded(name: str, cfg: Mapping, padded_by: Mapping | None = None) -> bool:
    """Whether size ``name`` (``w`` or ``w1``, ``w2``, ...) is traced data: a nonzero ``w_max`` is
    declared, or the maximum that ``padded_by`` (:attr:`Component.padded_by`) names for it."""
    if name.endswith("_max"):
        return False
    top = (padded_by or {}).get(name)
    return bool(cfg.get(name + "_max") or cfg.get(name.rstrip("0123456789") + "_max") or (top and cfg.get(top)))


def default_config(system: System, models: Sequence[str] | None, objectives: Sequence[str],
                   optimizers: Sequence[str], values: Mapping | None = None) -> dict:
    """The joint space's default configuration for the given classes, with ``values`` (flat,
    prefixed names) applied where they belong to a chosen class (e.g. a benchmark's hand-set
    weights); a value for a padded size (``ilqr:horizon``) also sets its maximum."""
    cs = config_space(system, models, objectives, optimizers, kinds=CLASS_KEYS if models else CLASS_KEYS[1:])
    values = {k: v for k, v in (values or {}).items() if k in cs}
    # a value given for a padded size sets its maximum too (as fixing it does): nothing to pad
    values.update({k + "_max": v for k, v in values.items()
                   if k + "_max" in cs and k + "_max" not in values and cs[k + "_max"].default_value})
    return plain({**cs.get_default_configuration(), **values})
