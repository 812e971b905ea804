"""The joint configuration space H = H_S x H_L x H_O (thesis 4.1.2) assembled from the catalog.

Each component's own space is added under its name as prefix (``"mlp:numhiddenlayers"``,
``"ilqr:horizon"``), active only when the class categorical (``model``, ``objective``,
``optimizer``) selects it. Incompatible pairs are forbidden from what the components declare:
an optimizer's :class:`~jmpc.optim.base.Requirements` against a model's
:class:`~jmpc.sysid.base.ModelTraits` and an objective's :class:`~jmpc.costs.base.CostTraits`.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

from ConfigSpace import Categorical, ConfigurationSpace, ForbiddenAndConjunction, ForbiddenEqualsClause

from jmpc._configspace import restrict

from jmpc.tune import _catalog
from jmpc.errors import JmpcError
from jmpc.types import System

DELIM = ":"
CLASS_KEYS = ("model", "objective", "optimizer")


def compatible(kind_a: str, meta_a: Any, kind_b: str, meta_b: Any) -> bool:
    """Whether a model/objective (``meta_a``: its traits) may be paired with an optimizer (``meta_b``:
    its :class:`~jmpc.optim.base.Requirements`, whose :meth:`refusal` is the rule)."""
    return meta_a is None or meta_b is None or meta_b.refusal(**{"cost" if kind_a == "objective" else "model": meta_a}) is None


def check_compatible(model_meta: Any, cost_meta: Any, requirements: Any, model_name: str = "model",
                     solver_name: str = "optimizer") -> None:
    """Raise a one-line :class:`JmpcError` unless the model and objective suit the optimizer
    (the same rule that forbids pairs in the joint space)."""
    why = requirements.refusal(model_meta, cost_meta) if requirements is not None else None
    if why:
        raise JmpcError(f"optimizer {solver_name!r} {why}" + (f"; {model_name!r} is not" if "model" in why else ""))


def config_space(system: System, models: Sequence[str] | None = None, objectives: Sequence[str] | None = None,
                 optimizers: Sequence[str] | None = None, fixed: Mapping | None = None,
                 bounds: Mapping | None = None, freeze: Sequence[str] = (), seed: int = 0,
                 kinds: Sequence[str] = CLASS_KEYS, exclude: Sequence[tuple] = ()) -> ConfigurationSpace:
    """The joint ConfigSpace over component classes and their prefixed hyperparameters.

    Args:
      system: the System (components size their spaces by n, m).
      models, objectives, optimizers: allowed class names (default: all registered).
      fixed: ``{"ilqr:horizon": 20}`` fix a hyperparameter; ``{"model": "mlp"}`` fix a class.
      bounds: ``{"mlp:learnrate": (1e-4, 1e-2)}`` (numbers) or ``{"mlp:activation": ["tanh"]}``.
      freeze: names fixed at their default value.
      kinds: which component kinds take part (``("model",)`` for SysID tuning).
      exclude: (model, optimizer) pairs forbidden as well, where both classes are choices of the
        space (more than one model and more than one optimizer allowed); auto mode's
        :data:`jmpc.tune._portfolio.AUTO_EXCLUDED`.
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
    comps = {kind: [_catalog.get(kind, n) for n in (chosen[kind] or _catalog.names(kind))] for kind in kinds}
    for kind in kinds:   # unnamed classes: only those that suit the system
        if not chosen[kind]:
            comps[kind] = [c for c in comps[kind] if c.applies is None or c.applies(system)]
    metas = {kind: {c.name: c.meta for c in cc} for kind, cc in comps.items()}
    free = "model" in metas and "optimizer" in metas and len(metas["model"]) > 1 and len(metas["optimizer"]) > 1
    excluded = {(a, o) for a, o in exclude if free and a in metas["model"] and o in metas["optimizer"]}
    defaults = _legal_defaults(metas, excluded)
    cs = ConfigurationSpace(seed=seed)
    class_hps = {kind: Categorical(kind, list(metas[kind]), default=defaults[kind]) for kind in kinds}
    cs.add(list(class_hps.values()))
    for kind, cc in comps.items():
        for c in cc:
            sub = c.space(system)
            for name in freeze:   # freeze = fix at the default of the component's own space
                if name.startswith(c.name + DELIM):
                    if name.split(DELIM, 1)[1] not in sub:
                        raise JmpcError(f"unknown hyperparameter {name}")
                    fixed.setdefault(name, sub[name.split(DELIM, 1)[1]].default_value)
            sub = restrict(sub, c.name, fixed, bounds, DELIM)
            if len(sub):
                parent = {"parent": class_hps[kind], "value": c.name} if len(cc) > 1 else None
                cs.add_configuration_space(c.name, sub, delimiter=DELIM, parent_hyperparameter=parent)
    prefixes = {c.name for cc in comps.values() for c in cc}
    for k in list(fixed) + list(bounds):
        if k not in cs and k.split(DELIM, 1)[0] not in prefixes:
            raise JmpcError(f"unknown hyperparameter {k}")
    if "optimizer" in class_hps:
        for kind in ("model", "objective"):
            if kind not in class_hps:
                continue
            bad = [(a, o) for a, ma in metas[kind].items() for o, mo in metas["optimizer"].items()
                   if not compatible(kind, ma, "optimizer", mo) or (kind == "model" and (a, o) in excluded)]
            if len(bad) == len(metas[kind]) * len(metas["optimizer"]):
                raise JmpcError(f"no allowed {kind} is compatible with any allowed optimizer")
            cs.add([ForbiddenAndConjunction(ForbiddenEqualsClause(class_hps[kind], a),
                                            ForbiddenEqualsClause(class_hps["optimizer"], o)) for a, o in bad])
        try:
            cs.get_default_configuration()
        except Exception:  # noqa: BLE001 - ConfigSpace needs a legal default
            raise JmpcError("the default configuration is forbidden; list a compatible model/optimizer first "
                            f"(models {list(metas.get('model', {}))}, optimizers {list(metas['optimizer'])})") from None
    return cs


def _legal_defaults(metas, excluded=frozenset()):
    """Default classes: the first listed ones that form a compatible (model, objective, optimizer),
    the model not paired with the optimizer in ``excluded``."""
    out = {k: next(iter(v)) for k, v in metas.items()}
    for o, mo in metas.get("optimizer", {}).items():
        pick = {"optimizer": o}
        for kind in ("model", "objective"):
            ok = [a for a, ma in metas.get(kind, {}).items() if compatible(kind, ma, "optimizer", mo)
                  and not (kind == "model" and (a, o) in excluded)]
            if kind in metas and not ok:
                break
            if ok:
                pick[kind] = ok[0]
        else:
            return pick
    return out


def split_config(config: Mapping) -> dict:
    """``{"model": (name, {hp: v}), "objective": ..., "optimizer": ...}`` from a flat configuration."""
    cfg = dict(config)
    out = {}
    for kind in CLASS_KEYS:
        if kind in cfg:
            name = cfg[kind]
            pre = name + DELIM
            out[kind] = (name, {k[len(pre):]: v for k, v in plain(cfg).items() if k.startswith(pre)})
    return out


def plain(config: Mapping) -> dict:
    """A configuration (or ConfigSpace ``Configuration``) as a dict of Python scalars (JSON-able, hashable)."""
    return {k: (v.item() if hasattr(v, "item") else v) for k, v in dict(config).items()}
