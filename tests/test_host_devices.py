"""jmpc._host: the CPU cores as XLA host devices, decided before JAX starts."""
import os
import subprocess
import sys

import pytest

PROBE = "import jmpc, jax; print(jax.device_count())"


def _run(env_extra, code=PROBE):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JMPC_HOST_DEVICES")}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)


def test_library_import_keeps_one_device_unless_asked():
    assert _run({}).stdout.strip() == "1"
    assert _run({"JMPC_HOST_DEVICES": "2"}).stdout.strip() == "2"


def test_existing_xla_flag_wins():
    r = _run({"JMPC_HOST_DEVICES": "2", "XLA_FLAGS": "--xla_force_host_platform_device_count=3"})
    assert r.stdout.strip() == "3"


@pytest.mark.parametrize("bad", ["0", "two", "-1"])
def test_bad_value_is_one_clear_error(bad):
    r = _run({"JMPC_HOST_DEVICES": bad})
    assert r.returncode != 0
    assert "JMPC_HOST_DEVICES must be a positive integer or 'auto'" in r.stderr
