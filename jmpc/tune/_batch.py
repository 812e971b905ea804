"""A diverse batch from SMAC (``--batch B``): ask a pool, keep B configurations that are both well
ranked and apart.

SMAC 2 has no batch acquisition: B consecutive asks return its acquisition maximiser's B best
candidates, which its local search finds next to one another (near-copies of one incumbent), so a
batch scores one configuration B times over. Here each model-based round asks a pool of
``pool * B`` candidates (SMAC's order is its ranking; its random interleaving stays in the pool)
and keeps B of them greedily by a local-penalisation rule (after González et al., 2016, "Batch
Bayesian optimisation via local penalisation", with the rank standing in for the acquisition
value): candidate i scores ``(1 - rank_i / P) * min(1, d_i / radius)``, d_i its distance to the
nearest kept one in ConfigSpace's normalised encoding. The first kept is SMAC's own first ask.
Initial-design configurations (Sobol, portfolio) are always kept, in order. Asked candidates left
out stay pending in SMAC's run history, so SMAC does not propose them again.
"""
from __future__ import annotations

import itertools
from typing import Sequence

import numpy as np

from jmpc._smac import ask


def config_distance(cs, a, b) -> float:
    """Root-mean-square distance of two configurations of ``cs`` in its normalised encoding:
    numeric dimensions in [0, 1], a categorical 0 when equal else 1, a dimension active in one
    configuration only 1, inactive in both 0."""
    from ConfigSpace.hyperparameters import CategoricalHyperparameter, Constant

    va, vb = np.asarray(a.get_array(), float), np.asarray(b.get_array(), float)
    d = np.zeros(len(va))
    for i, hp in enumerate(cs.values()):
        x, y = va[i], vb[i]
        if np.isnan(x) and np.isnan(y):
            continue
        if np.isnan(x) or np.isnan(y):
            d[i] = 1.0
        elif isinstance(hp, (CategoricalHyperparameter, Constant)):
            d[i] = float(x != y)
        else:
            d[i] = abs(x - y)
    return float(np.sqrt(np.mean(d ** 2))) if len(d) else 0.0


def diverse_select(cs, configs: Sequence, k: int, radius: float = 0.1) -> list[int]:
    """Indices of ``k`` of ``configs`` (best ranked first) chosen by the local-penalisation rule.

    The greedy rule can, rarely, keep a batch whose closest pair is closer than that of the first
    ``k`` (SMAC's own consecutive asks; ``tests/tune/test_batch.py`` has such a case); the first ``k`` are then
    kept instead, as they are both better ranked and farther apart. So the batch's smallest
    pairwise distance is never below the consecutive asks'."""
    P = len(configs)
    if k >= P:
        return list(range(P))
    D = np.array([[config_distance(cs, a, b) for b in configs] for a in configs])
    chosen = [0]
    while len(chosen) < k:
        near = D[:, chosen].min(1)
        score = (1.0 - np.arange(P) / P) * np.minimum(1.0, near / radius)
        score[chosen] = -np.inf
        chosen.append(int(np.argmax(score)))

    def closest(idx):
        return min((D[a, b] for a, b in itertools.combinations(idx, 2)), default=np.inf)

    first = list(range(k))
    return first if closest(chosen) < closest(first) else chosen


def _initial(info) -> bool:
    return str(getattr(info.config, "origin", "") or "").startswith("Initial")


def ask_batch(smac, B: int, pool: int = 3, radius: float = 0.1) -> list:
    """B trial infos from ``smac``: initial-design ones as asked, model-based ones chosen from a
    pool of ``pool`` times as many (:func:`diverse_select`); ``B == 1`` or ``pool <= 1``: SMAC's
    own asks. Fewer than B, possibly none, once SMAC finds no configuration it has not asked
    before (a small discrete space, e.g. ARX's ten histories, asked for 100 trials)."""
    from smac.main.exceptions import ConfigurationSpaceExhaustedException

    taken, cands = [], []
    try:
        if B <= 1 or pool <= 1:
            while len(taken) < B:
                taken.append(ask(smac))
            return taken
        while len(taken) < B and len(cands) < pool * (B - len(taken)):
            info = ask(smac)
            (taken if _initial(info) else cands).append(info)
    except (ConfigurationSpaceExhaustedException, StopIteration):   # its trial generator, once exhausted, stops
        if B <= 1 or pool <= 1 or len(taken) + len(cands) <= B:
            return taken + cands
    if len(taken) < B:
        cs = smac.scenario.configspace
        taken += [cands[i] for i in diverse_select(cs, [c.config for c in cands], B - len(taken), radius)]
    return taken
