"""A tuned-style configuration with a binary optimizer, saved and reloaded through
``jmpc.load_controller``, emits only valid valve patterns on the soft arm."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jmpc
from jmpc.benchmarks import softarm as sa
from jmpc.optim import binary
from jmpc.tasks import task_to_dict
from jmpc.tune import _catalog, default_config, register
from jmpc.tune._store import save_controller


@pytest.fixture
def registered():
    for c in binary.COMPONENTS:
        register(c)
    yield
    for c in binary.COMPONENTS:
        _catalog._USER["optimizer"].pop(c.name, None)


@pytest.mark.slow   # ~30 s on the shared 2-core CPU (data, fit and controller compiles)
@pytest.mark.parametrize("opt", ["bmppi", "round-mppi"])
def test_saved_binary_controller_emits_valve_patterns(registered, tmp_path, opt):
    data = sa.generate(jax.random.key(0), 6, 60)
    values = {f"{opt}:horizon": 5, f"{opt}:numtrajs": 32, f"{opt}:maxiter": 1, "arx:history": 2}
    cfg = default_config(sa.SYSTEM, ["arx"], ["quad"], [opt], values)
    model = jmpc.tune.build_model("arx", {"history": 2, "history_max": 0}, sa.SYSTEM)
    mp = model.fit(data, jax.random.key(0))
    task = sa.tasks("tune")[0]
    save_controller(str(tmp_path), cfg, sa.SYSTEM, [task_to_dict(task)], mp, seed=0)
    ctrl = jmpc.load_controller(str(tmp_path))
    x = np.asarray(task.init_states[0])
    s = ctrl.init(x)
    plant_state = sa.init(sa.DEFAULT_PARAMS, jnp.asarray(x))
    us = []
    for _ in range(6):
        u, s = ctrl.step(s, x)
        plant_state = sa.step(sa.DEFAULT_PARAMS, plant_state, jnp.asarray(u))
        x = np.asarray(plant_state.y)
        us.append(np.asarray(u))
    us = np.stack(us)
    assert set(np.unique(us)) <= {0.0, 1.0}
    assert not np.any((us[:, 0::2] == 1) & (us[:, 1::2] == 1))
