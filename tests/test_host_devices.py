"""jmpc.runtime: process settings (XLA host devices, compile cache, XLA flags) chosen before JAX
starts -- never by ``import jmpc``, always by the command line, on request by ``configure()``."""
import os
import subprocess
import sys

import pytest

CONFIGURE = "import jmpc.runtime as r; r.configure({}); import jax; "
DEVICES = "print(jax.device_count())"
CLEAN = ("XLA_FLAGS", "JMPC_HOST_DEVICES", "JAX_COMPILATION_CACHE_DIR", "JMPC_COMPILE_CACHE", "XDG_CACHE_HOME",
         "JMPC_XLA_DEFAULTS")


def _run(code, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k not in CLEAN}
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)


def test_import_jmpc_changes_no_global_state():
    code = ("import os, jmpc, jmpc.tune, jmpc.sim, jax; "
            "print(jax.device_count(), jax.config.jax_compilation_cache_dir, os.environ.get('XLA_FLAGS'))")
    for extra in ({}, {"JMPC_HOST_DEVICES": "2", "JMPC_COMPILE_CACHE": "on", "JMPC_XLA_DEFAULTS": "1"}):
        assert _run(code, extra).stdout.split() == ["1", "None", "None"]


def test_configure_sets_devices_env_wins_and_xla_flag_wins():
    assert _run(CONFIGURE.format('host_devices=2') + DEVICES).stdout.strip() == "2"
    assert _run(CONFIGURE.format('') + DEVICES).stdout.strip() == "1"
    assert _run(CONFIGURE.format('host_devices=2') + DEVICES, {"JMPC_HOST_DEVICES": "1"}).stdout.strip() == "1"
    r = _run(CONFIGURE.format('host_devices=2') + DEVICES, {"XLA_FLAGS": "--xla_force_host_platform_device_count=3"})
    assert r.stdout.strip() == "3"


@pytest.mark.parametrize("bad", ["0", "two", "-1"])
def test_bad_value_is_one_clear_error(bad):
    r = _run(CONFIGURE.format("") + DEVICES, {"JMPC_HOST_DEVICES": bad})
    assert r.returncode != 0 and "JMPC_HOST_DEVICES must be a positive integer or 'auto'" in r.stderr
    env = {k: v for k, v in os.environ.items() if k not in CLEAN}
    r = subprocess.run([sys.executable, "-m", "jmpc", "control", "--benchmark", "cartpole"], capture_output=True,
                       text=True, timeout=120, env={**env, "JMPC_HOST_DEVICES": bad})
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_command_line_configures_the_process(tmp_path):
    """`jmpc` itself: host devices auto, compile cache at its default place, XLA defaults added."""
    code = ("import sys, os; from jmpc.cli import main; import jmpc.runtime as r; "
            "r.configure(command_line=True); import jax; "
            "print(jax.device_count() == r.usable_cores(), jax.config.jax_compilation_cache_dir, "
            "'triton_gemm=false' in os.environ.get('XLA_FLAGS', ''))")
    out = _run(code, {"XDG_CACHE_HOME": str(tmp_path)}).stdout.split()
    assert out == ["True", str(tmp_path / "jmpc" / "xla"), "True"]


def test_compile_cache_policy(tmp_path, monkeypatch):
    from jmpc import runtime
    monkeypatch.delitem(sys.modules, "jax")          # the policy only acts before JAX starts
    for k in ("JAX_COMPILATION_CACHE_DIR", "JMPC_COMPILE_CACHE"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert runtime.use_compile_cache(default_on=False) is None
    assert runtime.use_compile_cache(default_on=True) == str(tmp_path / "jmpc" / "xla")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/elsewhere")
    assert runtime.use_compile_cache(default_on=True) == "/elsewhere"
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("JMPC_COMPILE_CACHE", "off")
    assert runtime.use_compile_cache(default_on=True) is None
    monkeypatch.setenv("JMPC_COMPILE_CACHE", str(tmp_path / "mine"))
    assert runtime.use_compile_cache(default_on=False) == str(tmp_path / "mine")


def test_xla_defaults_added_on_request_and_user_value_wins():
    code = "import os, jmpc.runtime as r; r.configure(xla_defaults=True); print(os.environ.get('XLA_FLAGS', ''))"
    assert "--xla_gpu_enable_triton_gemm=false" in _run(code).stdout
    mine = _run(code, {"XLA_FLAGS": "--xla_gpu_enable_triton_gemm=true"}).stdout
    assert "triton_gemm=true" in mine and "triton_gemm=false" not in mine
    assert "triton" not in _run(code, {"JMPC_XLA_DEFAULTS": "0"}).stdout
