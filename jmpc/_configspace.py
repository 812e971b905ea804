"""ConfigSpace manipulation the tuner needs and ConfigSpace lacks: restrict one component's space
(fix or re-bound hyperparameters, resolving the conditions a fixed parent decides) and count a
finite space. Kept apart like :mod:`jmpc._smac` and :mod:`jmpc._jaxopt`: third-party API details live here."""
from __future__ import annotations

from typing import Mapping

import ConfigSpace as CS
from ConfigSpace import Categorical, ConfigurationSpace, Constant
from ConfigSpace.hyperparameters import (CategoricalHyperparameter, OrdinalHyperparameter,
                                         UniformFloatHyperparameter, UniformIntegerHyperparameter)

from jmpc.errors import JmpcError


def restrict(space: ConfigurationSpace, prefix: str, fixed: Mapping, bounds: Mapping, delim: str = ":") -> ConfigurationSpace:
    """A copy of one component's ``space`` with hyperparameters fixed or re-bounded.

    ``fixed``/``bounds`` are keyed by the full name ``prefix:hp``. A fixed hyperparameter that
    parents a condition is resolved statically (its children become unconditional or vanish). A
    Constant may be fixed to another value (it is a declared setting), and fixing ``hp`` also
    fixes a Constant ``hp_max`` (a padded maximum; 0 declares padding off) to the same value. A
    maximum ``w_max`` fixed below the range of ``w`` (or of ``w1``, ``w2``, ...) bounds it. A
    maximum that stays 0 is dropped from the copy (a configuration without it is unpadded).
    """
    fix = {k.split(delim, 1)[1]: v for k, v in fixed.items() if k.startswith(prefix + delim)}
    bnd = {k.split(delim, 1)[1]: v for k, v in bounds.items() if k.startswith(prefix + delim)}
    for k in list(fix) + list(bnd):
        if k not in space:
            raise JmpcError(f"unknown hyperparameter {prefix}{delim}{k}; {prefix} has {', '.join(space.keys())}")
    for k in list(fix):   # fixing a padded size fixes its declared maximum too: nothing to pad
        top = space.get(k + "_max")
        if isinstance(top, Constant) and top.value and k + "_max" not in fix:   # a 0 maximum: padding off
            fix[k + "_max"] = fix[k]
    for k in list(fix):   # a maximum fixed lower than its sizes' ranges bounds them (``w_max``: w, w1, w2, ...)
        if not k.endswith("_max") or not fix[k]:
            continue
        base = k[:-4]
        for size in space.values():
            if not (size.name == base or (size.name.startswith(base) and size.name[len(base):].isdigit())):
                continue
            if isinstance(size, UniformIntegerHyperparameter) and size.name not in fix and fix[k] < size.upper:
                lo, hi = bnd.get(size.name, (size.lower, size.upper))
                hi = min(int(hi), int(fix[k]))
                if hi <= lo:
                    fix[size.name] = hi
                    bnd.pop(size.name, None)
                else:
                    bnd[size.name] = (lo, hi)
    # a padded maximum left at 0 (padding off) is no part of the joint space: an inert Constant
    # would only change SMAC's random stream (its forests draw features over every dimension);
    # the builders read a missing maximum as 0
    off = {hp.name for hp in space.values()
           if isinstance(hp, Constant) and hp.name.endswith("_max") and not fix.get(hp.name, hp.value)}
    if not fix and not bnd and not off:
        return space
    removed, unconditional = set(off), set()
    for cond in space.conditions:
        if not isinstance(cond, CS.conditions.Condition):
            if any(p.name in fix for p in cond.parents):
                raise JmpcError(f"cannot fix {prefix}{delim}{cond.parents[0].name}: it parents a compound condition")
            continue
        if cond.parent.name in fix:
            if cond.satisfied_by_value({cond.parent.name: fix[cond.parent.name]}):
                unconditional.add(cond.child.name)
            else:
                removed.add(cond.child.name)
        elif cond.parent.name in bnd and isinstance(cond.parent, UniformIntegerHyperparameter):
            lo, hi = bnd[cond.parent.name]   # a re-bounded integer parent: the condition may now always or never hold
            sat = {bool(cond.satisfied_by_value({cond.parent.name: v})) for v in range(int(lo), int(hi) + 1)}
            if sat == {True}:
                unconditional.add(cond.child.name)
            elif sat == {False}:
                removed.add(cond.child.name)
    new = ConfigurationSpace()
    hps = {}
    for hp in space.values():
        name = hp.name
        if name in removed:
            continue
        if name in fix:
            v = fix[name]
            try:   # a Constant is a declared setting (e.g. a padded maximum): fixing overrides it
                hp_legal = isinstance(hp, Constant) or hp.legal_value(v)
            except Exception:
                hp_legal = False
            if not hp_legal:
                raise JmpcError(f"value {v!r} is not legal for {prefix}{delim}{name}")
            hps[name] = Constant(name, v)
        elif name in bnd:
            lo, hi = bnd[name]
            if isinstance(hp, UniformFloatHyperparameter):
                if not (hp.lower <= lo < hi <= hp.upper):
                    raise JmpcError(f"bounds {lo, hi} for {prefix}{delim}{name} must lie inside [{hp.lower}, {hp.upper}]")
                d = min(max(hp.default_value, lo), hi)
                hps[name] = UniformFloatHyperparameter(name, lo, hi, default_value=d, log=hp.log)
            elif isinstance(hp, UniformIntegerHyperparameter):
                if not (hp.lower <= lo < hi <= hp.upper):
                    raise JmpcError(f"bounds {lo, hi} for {prefix}{delim}{name} must lie inside [{hp.lower}, {hp.upper}]")
                d = min(max(hp.default_value, lo), hi)
                hps[name] = UniformIntegerHyperparameter(name, int(lo), int(hi), default_value=int(d), log=hp.log)
            elif isinstance(hp, (CategoricalHyperparameter, OrdinalHyperparameter)):
                choices = list(bnd[name])
                old = list(hp.choices if hasattr(hp, "choices") else hp.sequence)
                if not choices or any(c not in old for c in choices):
                    raise JmpcError(f"choices {choices} for {prefix}{delim}{name} must be a subset of {old}")
                hps[name] = Categorical(name, choices, default=hp.default_value if hp.default_value in choices else choices[0])
            else:
                raise JmpcError(f"cannot bound {prefix}{delim}{name} ({type(hp).__name__})")
        else:
            hps[name] = hp
    new.add(list(hps.values()))
    conds = [c for c in space.conditions
             if not (isinstance(c, CS.conditions.Condition) and (c.parent.name in fix or c.child.name in removed))]
    conds = [c for c in conds if not (getattr(c, "child", None) is not None and c.child.name in unconditional)]
    new.add(ConfigurationSpace.substitute_hyperparameters_in_conditions(conds, new))
    kept = [f for f in space.forbidden_clauses if not (_forbidden_names(f) & removed)]   # a removed child's rule goes too
    forb = ConfigurationSpace.substitute_hyperparameters_in_forbiddens(kept, new)
    new.add(forb)
    return new


def _forbidden_names(clause) -> set:
    """Names of the hyperparameters a forbidden clause, relation or conjunction mentions."""
    if hasattr(clause, "components"):
        return set().union(*(_forbidden_names(c) for c in clause.components))
    if hasattr(clause, "left"):
        return {clause.left.name, clause.right.name}
    return {clause.hyperparameter.name}


def space_size(space) -> int | None:
    """Number of configurations of a finite space (integers and categoricals only), else None."""
    size = 1
    for hp in space.values():
        if isinstance(hp, UniformIntegerHyperparameter):
            size *= hp.upper - hp.lower + 1
        elif isinstance(hp, CategoricalHyperparameter):
            size *= len(hp.choices)
        elif not isinstance(hp, Constant):
            return None
    return size if not space.conditions and not space.forbidden_clauses else None
