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


CACHE_PROBE = "import jmpc, jax; print(jax.config.jax_compilation_cache_dir)"


def _cache_env(extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ("JAX_COMPILATION_CACHE_DIR", "JMPC_COMPILE_CACHE", "XDG_CACHE_HOME")}
    env.update(extra)
    return env


def test_compile_cache_off_for_library_import_on_when_asked(tmp_path):
    r = subprocess.run([sys.executable, "-c", CACHE_PROBE], env=_cache_env({}), capture_output=True, text=True,
                       timeout=120)
    assert r.stdout.strip() == "None"
    r = subprocess.run([sys.executable, "-c", CACHE_PROBE], env=_cache_env({"JMPC_COMPILE_CACHE": str(tmp_path)}),
                       capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == str(tmp_path)


def test_command_line_default_cache_dir_and_explicit_jax_setting_wins(tmp_path, monkeypatch):
    from jmpc import _host
    monkeypatch.delitem(sys.modules, "jax")          # the policy only acts before JAX starts
    for k in ("JAX_COMPILATION_CACHE_DIR", "JMPC_COMPILE_CACHE"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert _host.use_compile_cache(default_on=True) == str(tmp_path / "jmpc" / "xla")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/elsewhere")
    assert _host.use_compile_cache(default_on=True) == "/elsewhere"
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("JMPC_COMPILE_CACHE", "off")
    assert _host.use_compile_cache(default_on=True) is None


def test_xla_defaults_added_on_request_and_user_value_wins():
    code = "import os, jmpc; print(os.environ.get('XLA_FLAGS', ''))"
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JMPC_XLA_DEFAULTS")}
    out = lambda e: subprocess.run([sys.executable, "-c", code], env={**env, **e}, capture_output=True,
                                   text=True, timeout=120).stdout
    assert "xla_gpu_enable_triton_gemm" not in out({})                      # library import: unchanged
    assert "--xla_gpu_enable_triton_gemm=false" in out({"JMPC_XLA_DEFAULTS": "1"})
    mine = out({"JMPC_XLA_DEFAULTS": "1", "XLA_FLAGS": "--xla_gpu_enable_triton_gemm=true"})
    assert "triton_gemm=true" in mine and "triton_gemm=false" not in mine
