"""The component contract, for every component in the catalog: its declared ``static``
hyperparameters exist, and configurations equal on them build the same functions (so they share
one compiled program, :attr:`jmpc.tune.Pipeline.key`) whatever their other numbers are."""
import pytest

from jmpc import benchmarks
from jmpc.tune import get, names
from jmpc.tune._pipeline import build_pipeline

SYSTEM = benchmarks.get("cartpole").system
# the built-in components (test modules that register toys, some of which crash on purpose, may
# have been imported into the same process first)
ALL = [(kind, name) for kind in ("model", "objective", "optimizer") for name in names(kind)
       if get(kind, name).build.__module__.startswith("jmpc.")]


def _static_part(kind, built):
    if kind == "model":
        return built._replace(fit=None, hyper=None)   # hyper: the fit's traced numbers
    if kind == "objective":
        return built.cost
    return built[0]


@pytest.mark.parametrize("kind, name", ALL)
def test_declared_static_names_fix_the_structure(kind, name):
    _check_static(get(kind, name), kind, SYSTEM)


def test_system_specific_objective_keeps_the_contract():
    """A benchmark's own objective (the half-cheetah's ``cheetah``) on the system it is written for."""
    from jmpc.benchmarks.halfcheetah import SYSTEM as HC, objective_component
    _check_static(objective_component(), "objective", HC)


def _check_static(comp, kind, system):
    name = comp.name
    space = comp.space(system)
    space.seed(0)
    # a static name outside the space is one its ``unpadded`` hook writes (an MLP's init_width)
    extra = set()
    if comp.unpadded is not None:
        tops = {hp.name: 4 for hp in space.values() if hp.name.endswith("_max")}
        extra = set(comp.unpadded({**dict(space.get_default_configuration()), **tops})) - set(space.keys())
    assert set(comp.static) <= set(space.keys()) | extra, f"{name} declares static names its space lacks"
    for a, b in zip(space.sample_configuration(6), space.sample_configuration(6)):
        a, b = dict(a), dict(b)
        mixed = {**a, **{k: v for k, v in b.items() if k in a and k not in comp.static}}
        one, two = comp.build(a, system), comp.build(mixed, system)
        assert _static_part(kind, one) == _static_part(kind, two), (a, mixed)


def test_pipeline_key_is_shared_by_numeric_variants():
    cfg = {"model": "mlp", "mlp:numhiddenlayers": 1, "mlp:hiddensize1": 16, "mlp:activation": "tanh",
           "mlp:learnrate": 1e-2, "mlp:controlaffine": "no", "objective": "quad", "optimizer": "mppi",
           "mppi:horizon": 10, "mppi:numtrajs": 64, "mppi:maxiter": 1, "mppi:noisemagn": 0.2, "mppi:costscale": 1.0,
           "mppi:noisecorr": 0.0, "mppi:noisedecay": 1.0,
           **{f"quad:{p}{i}": 1.0 for p, k in (("qdiagvals", 4), ("fdiagvals", 4), ("rdiagvals", 1))
              for i in range(1, k + 1)}}
    other = {**cfg, "mlp:learnrate": 3e-3, "mppi:noisemagn": 0.5, "quad:qdiagvals1": 50.0}
    assert build_pipeline(cfg, SYSTEM).key == build_pipeline(other, SYSTEM).key
    assert build_pipeline(cfg, SYSTEM).key != build_pipeline({**cfg, "mppi:horizon": 12}, SYSTEM).key
