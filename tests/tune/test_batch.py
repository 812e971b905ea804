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


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_a_diverse_batch_is_farther_apart_than_consecutive_asks():
    """Over 4 SMAC seeds, the smallest distance within a 4-batch is never smaller with the pool,
    and larger in total. (One seed alone is no test: SMAC's model-based asks depend on the
    string-hash seed too, and on some seeds its own asks were already spread past the radius.)"""
    from smac.runhistory import TrialValue

    spreads = {1: [], 3: []}
    for seed in range(4):
        for pool in (1, 3):
            smac = _smac(seed)
            for _ in range(12):          # the Sobol design, then model-based trials, one at a time
                info = smac.ask()
                smac.tell(info, TrialValue(cost=_objective(info.config)))
            batch = ask_batch(smac, 4, pool=pool)
            assert len(batch) == 4 and len({tuple(sorted(dict(b.config).items())) for b in batch}) == 4
            spreads[pool].append(_min_pairwise(smac.scenario.configspace, [b.config for b in batch]))
    # batches already spread past the radius are kept as SMAC ranked them; closer ones are spread
    assert all(d3 >= d1 - 1e-12 for d1, d3 in zip(spreads[1], spreads[3])), spreads
    assert sum(spreads[3]) > sum(spreads[1]), spreads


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
