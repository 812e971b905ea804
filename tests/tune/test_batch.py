"""The diverse batch acquisition (``--batch B``, :mod:`jmpc.tune._batch`): its distance, its
selection rule, and on a real SMAC run a batch farther apart than SMAC's own consecutive asks."""
import itertools

import numpy as np
import pytest
from ConfigSpace import Categorical, Configuration, ConfigurationSpace, EqualsCondition, Float

from jmpc.tune._batch import ask_batch, config_distance, diverse_select


def _space(seed=0):
    cs = ConfigurationSpace(seed=seed)
    a, b, kind = Float("a", (0.0, 1.0)), Float("b", (0.0, 10.0)), Categorical("kind", ["p", "q"])
    only_q = Float("c", (0.0, 1.0))
    cs.add([a, b, kind, only_q, EqualsCondition(only_q, kind, "q")])
    return cs


def test_distance_in_the_normalised_encoding():
    cs = _space()
    p = Configuration(cs, values={"a": 0.2, "b": 5.0, "kind": "p"})
    q = Configuration(cs, values={"a": 0.6, "b": 5.0, "kind": "q", "c": 0.5})
    assert config_distance(cs, p, p) == 0.0
    # per dimension (sorted names a, b, c, kind): |0.2-0.6| = 0.4, 0, c active in q only: 1, kind differs: 1
    np.testing.assert_allclose(config_distance(cs, p, q), np.sqrt((0.4 ** 2 + 0 + 1 + 1) / 4), rtol=1e-12)
    q2 = Configuration(cs, values={"a": 0.6, "b": 7.5, "kind": "q", "c": 0.0})
    np.testing.assert_allclose(config_distance(cs, q, q2), np.sqrt((0 + 0.25 ** 2 + 0.5 ** 2 + 0) / 4), rtol=1e-12)


def test_selection_skips_near_copies_of_what_it_kept():
    cs = _space()
    best = Configuration(cs, values={"a": 0.5, "b": 5.0, "kind": "p"})
    copy = Configuration(cs, values={"a": 0.501, "b": 5.0, "kind": "p"})
    far = Configuration(cs, values={"a": 0.9, "b": 1.0, "kind": "p"})
    assert diverse_select(cs, [best, copy, far], 2) == [0, 2]
    assert diverse_select(cs, [best, copy, far], 3) == [0, 1, 2]
    # among equally distant candidates the better ranked one wins
    far2 = Configuration(cs, values={"a": 0.1, "b": 9.0, "kind": "p"})
    assert diverse_select(cs, [best, far, far2], 2) == [0, 1]


def test_a_greedy_pick_closer_than_the_first_k_falls_back_to_them():
    """Points on one axis where the penalised greedy rule alone keeps 0.59, 0.48, 0.53 (closest
    pair 0.05) while SMAC's first three, 0.59, 0.53, 0.65, are 0.06 apart: the first three win."""
    cs = ConfigurationSpace(seed=0)
    cs.add(Float("a", (0.0, 1.0)))
    xs = [0.59, 0.53, 0.65, 0.48, 0.56, 0.33, 0.31]
    configs = [Configuration(cs, values={"a": x}) for x in xs]
    D = np.abs(np.subtract.outer(xs, xs))
    # the rule by hand: after 0.59, 0.48 scores (1 - 3/7) * 1 against 0.53's (1 - 1/7) * 0.6, then
    # 0.53 scores (1 - 1/7) * 0.5 against 0.65's (1 - 2/7) * 0.6
    assert (1 - 3 / 7) * min(1, D[3, 0] / 0.1) > (1 - 1 / 7) * min(1, D[1, 0] / 0.1)
    assert (1 - 1 / 7) * min(1, D[1, [0, 3]].min() / 0.1) > (1 - 2 / 7) * min(1, D[2, [0, 3]].min() / 0.1)
    assert min(D[0, 3], D[0, 1], D[3, 1]) < min(D[0, 1], D[0, 2], D[1, 2])
    assert diverse_select(cs, configs, 3) == [0, 1, 2]


def _smac(seed):
    from smac import HyperparameterOptimizationFacade as HPO, Scenario
    import tempfile

    cs = _space(seed)
    sc = Scenario(cs, deterministic=True, n_trials=200, seed=seed, output_directory=tempfile.mkdtemp())
    design = HPO.get_initial_design(sc, n_configs=6)
    return HPO(sc, target_function=lambda config, seed=0: 0.0, overwrite=True, logging_level=40,
               intensifier=HPO.get_intensifier(sc, max_config_calls=1), initial_design=design)


def _objective(c):
    return (c["a"] - 0.3) ** 2 + (c["b"] / 10 - 0.7) ** 2 + (0.2 if c["kind"] == "p" else c["c"] ** 2)


def _min_pairwise(cs, configs):
    return min(config_distance(cs, a, b) for a, b in itertools.combinations(configs, 2))


@pytest.mark.slow   # 10-75 s on the 2-core box (docs/results/ci.md, session 9)
def test_a_diverse_batch_is_farther_apart_than_consecutive_asks():
    """Over 4 SMAC seeds, a 4-batch chosen from 12 consecutive model-based asks is never closer
    together than the first 4 of the same asks (SMAC's own batch), and farther apart in total; and
    ``ask_batch`` on such a run returns 4 distinct configurations. Both batches come from the same
    asks: two SMAC instances of one seed need not ask the same candidates (their asks depend on the
    string-hash seed too; session 29's slow tier compared two instances and failed on one seed)."""
    from jmpc._smac import ask

    spreads = {1: [], 3: []}
    for seed in range(4):
        smac = _tell_12(seed)
        cs = smac.scenario.configspace
        pool = [ask(smac).config for _ in range(12)]
        spreads[1].append(_min_pairwise(cs, pool[:4]))
        spreads[3].append(_min_pairwise(cs, [pool[i] for i in diverse_select(cs, pool, 4)]))
        if seed == 0:   # the same run, asked on: its next batch
            batch = ask_batch(smac, 4, pool=3)
            assert len(batch) == 4 and len({tuple(sorted(dict(b.config).items())) for b in batch}) == 4
    # batches already spread past the radius are kept as SMAC ranked them; closer ones are spread
    assert all(d3 >= d1 - 1e-12 for d1, d3 in zip(spreads[1], spreads[3])), spreads
    assert sum(spreads[3]) > sum(spreads[1]), spreads


def _tell_12(seed):
    from smac.runhistory import TrialValue

    smac = _smac(seed)
    for _ in range(12):          # the Sobol design, then model-based trials, one at a time
        info = smac.ask()
        smac.tell(info, TrialValue(cost=_objective(info.config)))
    return smac


def test_initial_design_is_kept_in_order():
    smac = _smac(1)
    expected = [smac.ask() for _ in range(3)]
    again = _smac(1)
    got = ask_batch(again, 3, pool=3)
    assert [dict(g.config) for g in got] == [dict(e.config) for e in expected]


def test_unseen_draws_only_untried_configurations_of_a_conditional_space_until_none_is_left():
    """The fallback for SMAC's "space exhausted": configurations not yet tried, each once, checked
    against the space enumerated by hand (a categorical with a conditional integer: 1 + 3 = 4)."""
    from ConfigSpace import Integer

    from jmpc.tune._loop import unseen
    from jmpc.tune._space import plain

    cs = ConfigurationSpace(seed=0)
    use = Categorical("use", ["no", "yes"])
    deg = Integer("deg", (1, 3))
    cs.add([use, deg, EqualsCondition(deg, use, "yes")])
    every = [{"use": "no"}] + [{"use": "yes", "deg": d} for d in (1, 2, 3)]
    seen = [every[0], every[2]]
    got = [plain(c) for c in unseen(cs, seen, 5)]
    assert sorted(got, key=str) == sorted([every[1], every[3]], key=str)   # the two untried, once each
    assert [plain(c) for c in unseen(cs, seen, 1)][0] in (every[1], every[3])
    assert unseen(cs, every, 3) == []
