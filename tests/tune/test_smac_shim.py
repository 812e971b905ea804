"""jmpc._smac.ask: SMAC's model-based asks print no stray numpy warnings."""
import warnings

from smac import HyperparameterOptimizationFacade as HPO, Scenario
from smac.runhistory import TrialValue

from jmpc import benchmarks
from jmpc._smac import ask
from jmpc.tune import config_space


def test_model_based_asks_raise_no_runtime_warning(tmp_path):
    """On jmpc's joint space (as ``jmpc tune --model auto`` builds it) SMAC 2.4's local search warns."""
    cs = config_space(benchmarks.get("cartpole").system, seed=0)
    sc = Scenario(cs, deterministic=True, n_trials=12, seed=0, output_directory=tmp_path)
    smac = HPO(sc, lambda config, seed=0: 0.0, overwrite=True, logging_level=40,
               initial_design=HPO.get_initial_design(sc, n_configs=2))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)   # any stray numpy warning fails the test
        for _ in range(6):                               # past the initial design: model-based asks
            info = ask(smac)
            smac.tell(info, TrialValue(cost=float(len(str(dict(info.config))) % 7)))
