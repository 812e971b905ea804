"""Memoised fit programs are bounded: a long tuning over many structures does not run out of
memory mappings (``jmpc._memo``; a 100-trial GP SysID tuning died at trial 69 before)."""
import importlib

import jax
import pytest

from jmpc import benchmarks
from jmpc._memo import PROGRAMS_KEPT, mappings
from jmpc.sysid import gp


@pytest.mark.slow
@pytest.mark.skipif(mappings() is None, reason="counts the process's memory mappings (Linux)")
def test_fits_of_many_gp_structures_do_not_keep_every_program():
    gp_module = importlib.import_module("jmpc.sysid.gp")
    gp_module._build.cache_clear()      # other tests' fits would be evicted first, not counted
    gp_module._fit_with.cache_clear()
    data = benchmarks.get("pendulum").generate(jax.random.key(0), 4, 20)
    counts = range(2, 2 + PROGRAMS_KEPT + 6)
    after = []
    for k in counts:   # one compiled fit per inducing count (unpadded)
        model = gp(inducingcount=k, steps=2, batch_size=16)
        jax.block_until_ready(model.fit(data, jax.random.key(1)))
        after.append(mappings()[0])
    grow = (after[PROGRAMS_KEPT - 1] - after[0]) / (PROGRAMS_KEPT - 1)   # mappings a kept fit adds
    assert grow > 50, f"each new GP fit should map its program, got {grow:.0f} mappings a fit"
    # past the bound, each new program replaces the oldest: six more fits add far less than six fits' worth
    assert after[-1] - after[PROGRAMS_KEPT - 1] < 2 * grow, after
