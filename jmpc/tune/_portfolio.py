"""A portfolio initial design for tuning over component classes (``--model auto --optimizer auto``).

A Sobol design over the joint space spends its first trials on random classes with random
weights; on a swing-up most of those score the crash-like ceiling (the pole never comes up), so
SMAC's forest sees a flat landscape and its model-based asks are blind (measured on cart-pole:
the first 6 auto trials all scored 201). The portfolio starts instead from one configuration per
robust (model, optimizer) pair, each at its components' defaults with quadratic weights set from
the task and the data (:func:`task_weights`) or from hand-set values (a benchmark's
``CONTROL_DEFAULTS``). SMAC's model-based search starts from there.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from jmpc.costs.objectives import WEIGHT_RANGE, quad_config
from jmpc.data import Dataset
from jmpc.types import Task

#: (model, optimizer, values) in the order the portfolio tries them: nonlinear models with iLQR
#: and MPPI first (swing-ups need them), SINDy first of all (its fit runs on the host in well
#: under a second: on cart-pole its default trigonometric library with iLQR and the task's
#: weights swung up on the first trial, docs/results/tuning.md); iLQR at horizon 20 and at 40
#: (one compiled program under its padded maximum; a plant that must pump its swing-up, like the
#: torque-limited pendulum, needs a longer horizon); a linear model with LQR last (a regulator)
PAIRS: tuple = (("sindy", "ilqr", {}), ("sindy", "ilqr", {"ilqr:horizon": 40}), ("mlp", "ilqr", {}),
                ("mlp", "ilqr", {"ilqr:horizon": 40}), ("sindy", "mppi", {}), ("mlp", "mppi", {}),
                ("koopman", "ilqr", {}), ("arx", "lqr", {}))


#: padded maxima auto mode declares (issue 11: one compiled program per class pair): every size
#: up to them is traced data. They also bound the sizes SMAC may propose, and the maximal network,
#: library or sample set is what every trial of that class runs, so the maxima are the moderate end
#: of Table 4.1's ranges. Measured per trial (cart-pole, 4-member surrogate, 200-step closed loops
#: on one core; ``benchmarks/trial_cost.py``, docs/results/tuning.md session 11): an MLP of 3 x 128
#: made a warm MLP + iLQR trial 10.3 s and MLP + MPPI (400 samples) 97 s; 3 x 64 takes 4.6 s and
#: 44 s (2 x 64: 3.2 s and 32 s), so the MLP pads to 3 x 64 and MPPI to 200 samples and 3
#: iterations (a padded sample or iteration costs what a real one does). SINDy/Koopman polynomials
#: go to degree 3 and Fourier terms to frequency 2 (session 7's auto runs spent 287-739 s on
#: degree-8 libraries that never scored better); a GP has at most 64 inducing points; ARX windows
#: go to 5 (an ARX model's state is its window). The quadratic objective compiles as
#: quad+gaussreg at weight 0 (one program for both objective classes). A name a component does
#: not declare is skipped.
AUTO_MAXIMA: dict = {"mlp:numhiddenlayers_max": 3, "mlp:hiddensize_max": 64, "arx:history_max": 5,
                     "sindy:polydegree_max": 3, "sindy:trigfreq_max": 2, "koopman:polydegree_max": 3,
                     "koopman:trigfreq_max": 2, "gp:inducingcount_max": 64,
                     "mppi:maxiter_max": 3, "mppi:numtrajs_max": 200, "quad:gaussreg_max": 1}


#: (model, optimizer) pairs auto mode leaves out while both classes are free. Direct transcription
#: over ARX or Koopman plans in the model's own state (an ARX window, a lifted basis: 14-49
#: dimensions here), a dense KKT system of H * (nz + m) variables inverted at every SQP iteration,
#: to solve the horizon problem that QP-MPC solves exactly in condensed form over the H * m
#: controls (for an affine model and a quadratic objective both are the one convex QP). In
#: sessions 9-10 ARX + DT timed out in all 17 of its trials (120 s limit) and Koopman + DT in 5 of
#: 8. A user who names the optimizer (``--optimizer dt``) or the model still gets the pair
#: (:func:`jmpc.tune.config_space`'s ``exclude``).
AUTO_EXCLUDED: tuple = (("arx", "dt"), ("koopman", "dt"))


def auto_maxima(system, classes: Mapping, fixed: Mapping, bounds: Mapping, maxima: Mapping = AUTO_MAXIMA) -> dict:
    """The ``maxima`` that apply: of an allowed class (``classes``: ``{kind: names or None (every
    one)}``), declared by its space, and of a component whose padded sizes the user neither fixes
    nor bounds (a fixed or bounded size, or maximum, is the user's structure: padding it to another
    maximum would only cost run time)."""
    from jmpc.tune import _catalog

    owner = {}
    for kind, names in classes.items():
        allowed = set(names) if names else set(_catalog.names(kind))
        if kind in fixed:
            allowed = {fixed[kind]}
        owner.update({name: kind for name in allowed})
    user = set(fixed) | set(bounds)
    ours: dict = {}
    for name, top in maxima.items():
        comp, hp = name.split(":", 1)
        if comp in owner and hp in _catalog.get(owner[comp], comp).space(system):
            ours.setdefault(comp, {})[name] = top
    out = {}
    for comp, tops in ours.items():   # a component's maxima go together (an MLP pads depth and width)
        bases = [name[:-4] for name in tops]
        if not any(k.startswith(b) for k in user for b in bases):
            out.update(tops)
    return out


def rate_dims(data: Dataset, dt: float, r2: float = 0.9) -> set:
    """State dimensions that are rates of others, found in the data.

    x_j is a rate when the finite difference (x_i(t+1) - x_i(t)) / dt of another dimension is
    explained by x_j (squared correlation above ``r2``: theta' = omega), or by a product x_j x_k
    (sin(theta)' = cos(theta) omega, an angle logged as cos/sin); of a product's two factors the
    rate is the one that more of the detected relations share.

    Returns:
      the set of rate dimensions (indices).
    """
    X, _, X1 = data.transitions()
    n = X.shape[1]
    if len(X) < 3:
        return set()
    D = (X1 - X) / dt

    def r2_of(a, b):
        a, b = a - a.mean(), b - b.mean()
        den = np.sqrt((a @ a) * (b @ b))
        return 0.0 if den < 1e-12 else float((a @ b) / den) ** 2

    rates, products = set(), []
    for i in range(n):
        lin = [(r2_of(D[:, i], X[:, j]), j) for j in range(n) if j != i]
        best = max(lin, default=(0.0, None))
        if best[0] > r2:
            rates.add(best[1])
            continue
        prod = [(r2_of(D[:, i], X[:, j] * X[:, k]), j, k) for j in range(n) for k in range(j + 1, n)]
        prod = [p for p in prod if p[0] > r2]
        if prod:
            products.append(max(prod)[1:])
    counts = {}
    for j, k in products:
        counts[j] = counts.get(j, 0) + 1
        counts[k] = counts.get(k, 0) + 1
    for j, k in products:
        if counts[j] != counts[k]:
            rates.add(j if counts[j] > counts[k] else k)
    return rates


def task_weights(task: Task, data: Dataset, goal_weight: float = 100.0, rate_weight: float = 1.0,
                 other_rate_weight: float = 0.01, control_weight: float = 1e-3, terminal: float = 1.0,
                 name: str = "quad") -> dict:
    """Quadratic weights from what the task scores and which states are rates (:func:`rate_dims`).

    Q_i = ``goal_weight`` on the dimensions the task's metric reads (its ``dims``; every one if it
    names none) that are not rates, ``rate_weight`` on metric rates and on unscored non-rates,
    ``other_rate_weight`` on unscored rates: a swing-up must be free to build up speed. F =
    ``terminal`` * Q, R = ``control_weight``. On cart-pole and the pendulum this rule gives the
    benchmarks' hand-set weights' order (Q = 100 on the angle, 1 on its rate).

    Returns:
      flat configuration values (``"quad:qdiagvals1"``, ...).
    Example::

        task_weights(bm.task, data)   # {'quad:qdiagvals1': 100.0, 'quad:qdiagvals2': 1.0, ...}
    """
    dims = task.metric.spec.get("dims") if isinstance(task.metric.spec, Mapping) else None
    dims = set(range(task.system.n)) if dims is None else {int(d) for d in dims}
    rates = rate_dims(data, task.system.dt)
    Q = np.array([(rate_weight if i in rates else goal_weight) if i in dims
                  else (other_rate_weight if i in rates else rate_weight) for i in range(task.system.n)])
    lo, hi = WEIGHT_RANGE
    Q = np.clip(Q, lo, hi)
    return quad_config(Q, np.clip(terminal * Q, lo, hi), np.full(task.system.m, np.clip(control_weight, lo, hi)), name)


def portfolio(cs, hints: Mapping, pairs: Sequence[tuple] = PAIRS, fallback: bool = False) -> list[dict]:
    """The portfolio's configurations that ``cs`` (the joint space) holds.

    Each is the space's default for a (model, optimizer) pair of ``pairs`` with the first
    objective the space allows, ``hints`` and then the pair's own values (flat) applied where they
    belong to the chosen classes and lie inside the space's ranges; pairs the space lacks or
    forbids are skipped, and so are repeats. With ``fallback``, a space that no pair fits (an
    optimizer class the pairs do not name, e.g. direct transcription alone) gets one
    configuration: its first model and optimizer at their defaults, with ``hints`` applied.

    Returns:
      flat configurations (dicts), at most one per pair.
    """
    from ConfigSpace import Configuration
    from ConfigSpace.util import deactivate_inactive_hyperparameters

    from jmpc.tune._space import plain

    def choices(kind):
        return list(cs[kind].choices) if kind in cs else []

    objectives = choices("objective")
    if not objectives:
        return []
    objective = "quad" if "quad" in objectives else objectives[0]
    models = choices("model")   # none: the model is fixed outside the space (a decoupled control phase)
    out, seen = [], set()
    if fallback and not any((not models or m in models) and o in choices("optimizer") for m, o, _ in pairs):
        pairs = [(models[0] if models else None, choices("optimizer")[0], {})]
    for model, optimizer, own in pairs:
        if (models and model not in models) or optimizer not in choices("optimizer"):
            continue
        if not models:
            model = None
        chosen = {model, objective, optimizer} - {None}
        values = {"objective": objective, "optimizer": optimizer, **({"model": model} if model else {})}
        for hp in cs.values():
            pre = hp.name.split(":", 1)[0]
            if hp.name in values or pre not in chosen:
                continue
            v = own.get(hp.name, hints.get(hp.name, hp.default_value))
            try:
                legal = hp.legal_value(v)
            except Exception:  # noqa: BLE001 - a hint of the wrong type is not legal
                legal = False
            values[hp.name] = v if legal else hp.default_value
        try:
            config = deactivate_inactive_hyperparameters(values, cs)
            Configuration(cs, values=dict(config)).check_valid_configuration()
        except Exception:  # noqa: BLE001 - a forbidden or inconsistent pair is not in the portfolio
            continue
        config = plain(config)
        key = tuple(sorted(config.items()))
        if key not in seen:
            seen.add(key)
            out.append(config)
    return out
