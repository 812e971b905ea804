"""The joint configuration space H = H_S x H_L x H_O (thesis 4.1.2) assembled from the catalog.

Each component's own space is added under its name as prefix (``"mlp:numhiddenlayers"``,
``"ilqr:horizon"``), active only when the class categorical (``model``, ``objective``,
``optimizer``) selects it. Incompatible pairs are forbidden from what the components declare:
an optimizer's :class:`~jmpc.optim.base.Requirements` against a model's
:class:`~jmpc.sysid.base.ModelTraits` and an objective's :class:`~jmpc.costs.base.CostTraits`.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import ConfigSpace as CS
from ConfigSpace import (Categorical, ConfigurationSpace, Constant, ForbiddenAndConjunction,
                         ForbiddenEqualsClause)
from ConfigSpace.hyperparameters import (CategoricalHyperparameter, OrdinalHyperparameter,
                                         UniformFloatHyperparameter, UniformIntegerHyperparameter)

from jmpc.tune import _catalog
from jmpc.errors import JmpcError
from jmpc.types import System

DELIM = ":"
CLASS_KEYS = ("model", "objective", "optimizer")


def compatible(kind_a: str, meta_a: Any, kind_b: str, meta_b: Any) -> bool:
    """Whether a model/objective (``meta_a`` traits) may be paired with an optimizer (``meta_b``).

    LQR/QP need ``linear`` models and ``quadratic`` costs; iLQR/DT need ``differentiable`` models
    and ``twice_differentiable`` costs. Missing metadata means "no constraint".
    """
    if meta_a is None or meta_b is None:
        return True
    req = meta_b
    if kind_a == "model":
        if getattr(req, "linear_model", False) and not getattr(meta_a, "linear", False):
            return False
        if getattr(req, "differentiable_model", False) and not getattr(meta_a, "differentiable", True):
            return False
    elif kind_a == "objective":
        if getattr(req, "quadratic_cost", False) and not getattr(meta_a, "quadratic", True):
            return False
        if getattr(req, "twice_differentiable_cost", False) and not getattr(meta_a, "twice_differentiable", True):
            return False
    return True


def check_compatible(model_meta: Any, cost_meta: Any, requirements: Any, model_name: str = "model",
                     solver_name: str = "optimizer") -> None:
    """Raise a one-line :class:`JmpcError` unless the model and objective suit the optimizer
    (:func:`compatible`; the same rule that forbids pairs in the joint space)."""
    if not compatible("model", model_meta, "optimizer", requirements):
        need = "linear" if getattr(requirements, "linear_model", False) else "differentiable"
        raise JmpcError(f"optimizer {solver_name!r} needs a {need} model; {model_name!r} is not")
    if not compatible("objective", cost_meta, "optimizer", requirements):
        raise JmpcError(f"optimizer {solver_name!r} needs a quadratic, twice differentiable objective")


def _override(space: ConfigurationSpace, prefix: str, fixed: Mapping, bounds: Mapping) -> ConfigurationSpace:
    """A copy of one component's ``space`` with hyperparameters fixed or re-bounded.

    ``fixed``/``bounds`` are keyed by the full name ``prefix:hp``. A fixed hyperparameter that
    parents a condition is resolved statically (its children become unconditional or vanish).
    """
    fix = {k.split(DELIM, 1)[1]: v for k, v in fixed.items() if k.startswith(prefix + DELIM)}
    bnd = {k.split(DELIM, 1)[1]: v for k, v in bounds.items() if k.startswith(prefix + DELIM)}
    for k in list(fix) + list(bnd):
        if k not in space:
            raise JmpcError(f"unknown hyperparameter {prefix}{DELIM}{k}; {prefix} has {', '.join(space.keys())}")
    if not fix and not bnd:
        return space
    removed, unconditional = set(), set()
    for cond in space.conditions:
        if not isinstance(cond, CS.conditions.Condition):
            if any(p.name in fix for p in cond.parents):
                raise JmpcError(f"cannot fix {prefix}{DELIM}{cond.parents[0].name}: it parents a compound condition")
            continue
        if cond.parent.name in fix:
            if cond.satisfied_by_value({cond.parent.name: fix[cond.parent.name]}):
                unconditional.add(cond.child.name)
            else:
                removed.add(cond.child.name)
    new = ConfigurationSpace()
    hps = {}
    for hp in space.values():
        name = hp.name
        if name in removed:
            continue
        if name in fix:
            v = fix[name]
            try:
                hp_legal = hp.legal_value(v)
            except Exception:
                hp_legal = False
            if not hp_legal:
                raise JmpcError(f"value {v!r} is not legal for {prefix}{DELIM}{name}")
            hps[name] = Constant(name, v)
        elif name in bnd:
            lo, hi = bnd[name]
            if isinstance(hp, UniformFloatHyperparameter):
                if not (hp.lower <= lo < hi <= hp.upper):
                    raise JmpcError(f"bounds {lo, hi} for {prefix}{DELIM}{name} must lie inside [{hp.lower}, {hp.upper}]")
                d = min(max(hp.default_value, lo), hi)
                hps[name] = UniformFloatHyperparameter(name, lo, hi, default_value=d, log=hp.log)
            elif isinstance(hp, UniformIntegerHyperparameter):
                if not (hp.lower <= lo < hi <= hp.upper):
                    raise JmpcError(f"bounds {lo, hi} for {prefix}{DELIM}{name} must lie inside [{hp.lower}, {hp.upper}]")
                d = min(max(hp.default_value, lo), hi)
                hps[name] = UniformIntegerHyperparameter(name, int(lo), int(hi), default_value=int(d), log=hp.log)
            elif isinstance(hp, (CategoricalHyperparameter, OrdinalHyperparameter)):
                choices = list(bnd[name])
                old = list(hp.choices if hasattr(hp, "choices") else hp.sequence)
                if not choices or any(c not in old for c in choices):
                    raise JmpcError(f"choices {choices} for {prefix}{DELIM}{name} must be a subset of {old}")
                hps[name] = Categorical(name, choices, default=hp.default_value if hp.default_value in choices else choices[0])
            else:
                raise JmpcError(f"cannot bound {prefix}{DELIM}{name} ({type(hp).__name__})")
        else:
            hps[name] = hp
    new.add(list(hps.values()))
    conds = [c for c in space.conditions
             if not (isinstance(c, CS.conditions.Condition) and (c.parent.name in fix or c.child.name in removed))]
    conds = [c for c in conds if not (getattr(c, "child", None) is not None and c.child.name in unconditional)]
    new.add(ConfigurationSpace.substitute_hyperparameters_in_conditions(conds, new))
    forb = ConfigurationSpace.substitute_hyperparameters_in_forbiddens(space.forbidden_clauses, new)
    new.add(forb)
    return new


def config_space(system: System, models: Sequence[str] | None = None, objectives: Sequence[str] | None = None,
                 optimizers: Sequence[str] | None = None, fixed: Mapping | None = None,
                 bounds: Mapping | None = None, freeze: Sequence[str] = (), seed: int = 0,
                 kinds: Sequence[str] = CLASS_KEYS) -> ConfigurationSpace:
    """The joint ConfigSpace over component classes and their prefixed hyperparameters.

    Args:
      system: the System (components size their spaces by n, m).
      models, objectives, optimizers: allowed class names (default: all registered).
      fixed: ``{"ilqr:horizon": 20}`` fix a hyperparameter; ``{"model": "mlp"}`` fix a class.
      bounds: ``{"mlp:learnrate": (1e-4, 1e-2)}`` (numbers) or ``{"mlp:activation": ["tanh"]}``.
      freeze: names fixed at their default value.
      kinds: which component kinds take part (``("model",)`` for SysID tuning).
    Returns:
      A ConfigurationSpace with categoricals ``model``/``objective``/``optimizer``, conditional
      component hyperparameters and forbidden incompatible (model, optimizer) and
      (objective, optimizer) pairs.

    Example::

        cs = config_space(bm.system, models=["mlp"], optimizers=["ilqr"], fixed={"ilqr:horizon": 20})
    """
    fixed = dict(fixed or {})
    bounds = dict(bounds or {})
    chosen = {"model": models, "objective": objectives, "optimizer": optimizers}
    for k in CLASS_KEYS:
        if k in fixed:
            chosen[k] = [fixed.pop(k)]
    cs = ConfigurationSpace(seed=seed)
    class_hps, metas = {}, {}
    comps_by_kind = {}
    for kind in kinds:
        names = list(chosen[kind]) if chosen[kind] else _catalog.names(kind)
        if not names:
            raise JmpcError(f"no {kind} components are registered")
        comps = [_catalog.get(kind, n) for n in names]
        comps_by_kind[kind] = comps
        metas[kind] = {c.name: c.meta for c in comps}
    defaults = _legal_defaults(metas)
    for kind in kinds:
        names = names_of(comps_by_kind[kind])
        hp = Categorical(kind, names, default=defaults[kind])
        class_hps[kind] = hp
        cs.add(hp)
    # freeze = fix at the default of the component's own space
    for kind, comps in comps_by_kind.items():
        for c in comps:
            sub = c.space(system)
            for name in freeze:
                if name.startswith(c.name + DELIM):
                    hp = name.split(DELIM, 1)[1]
                    if hp not in sub:
                        raise JmpcError(f"unknown hyperparameter {name}")
                    fixed.setdefault(name, sub[hp].default_value)
            sub = _override(sub, c.name, fixed, bounds)
            if len(sub) == 0:
                continue
            if len(names_of(comps)) == 1:
                cs.add_configuration_space(c.name, sub, delimiter=DELIM)
            else:
                cs.add_configuration_space(c.name, sub, delimiter=DELIM,
                                           parent_hyperparameter={"parent": class_hps[kind], "value": c.name})
    known = {k for k in cs.keys()}
    for k in list(fixed) + list(bounds):
        if k not in known and k.split(DELIM, 1)[0] not in {c.name for cc in comps_by_kind.values() for c in cc}:
            raise JmpcError(f"unknown hyperparameter {k}")
    if "optimizer" in class_hps:
        opt = class_hps["optimizer"]
        forbidden = []
        for kind in ("model", "objective"):
            if kind not in class_hps:
                continue
            for a, ma in metas[kind].items():
                for o, mo in metas["optimizer"].items():
                    if not compatible(kind, ma, "optimizer", mo):
                        forbidden.append(ForbiddenAndConjunction(ForbiddenEqualsClause(class_hps[kind], a),
                                                                 ForbiddenEqualsClause(opt, o)))
        for kind in ("model", "objective"):
            if kind in class_hps and not any(compatible(kind, metas[kind][a], "optimizer", metas["optimizer"][o])
                                             for a in metas[kind] for o in metas["optimizer"]):
                raise JmpcError(f"no allowed {kind} is compatible with any allowed optimizer")
        if forbidden:
            cs.add(forbidden)
        _fix_default(cs, metas, class_hps)
    return cs


def _legal_defaults(metas):
    """Default classes: the first listed ones that form a compatible (model, objective, optimizer)."""
    out = {k: next(iter(v)) for k, v in metas.items()}
    if "optimizer" not in metas:
        return out
    for o, mo in metas["optimizer"].items():
        pick = {"optimizer": o}
        for kind in ("model", "objective"):
            if kind in metas:
                ok = [a for a, ma in metas[kind].items() if compatible(kind, ma, "optimizer", mo)]
                if not ok:
                    break
                pick[kind] = ok[0]
        else:
            return pick
    return out


def names_of(comps):
    return [c.name for c in comps]


def _fix_default(cs, metas, class_hps):
    """ConfigSpace requires a legal default: if the default pair is forbidden, pick a legal one."""
    try:
        cs.get_default_configuration()
    except Exception:
        pass
    else:
        return
    raise JmpcError("the default configuration is forbidden; list a compatible model/optimizer first "
                    f"(models {list(metas.get('model', {}))}, optimizers {list(metas['optimizer'])})")


def split_config(config: Mapping) -> dict:
    """``{"model": (name, {hp: v}), "objective": ..., "optimizer": ...}`` from a flat configuration."""
    cfg = dict(config)
    out = {}
    for kind in CLASS_KEYS:
        if kind in cfg:
            name = cfg[kind]
            pre = name + DELIM
            out[kind] = (name, {k[len(pre):]: _py(v) for k, v in cfg.items() if k.startswith(pre)})
    return out


def _py(v):
    """NumPy scalars -> Python scalars (JSON-able, hashable)."""
    return v.item() if hasattr(v, "item") else v
