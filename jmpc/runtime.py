"""Process-wide JAX/XLA settings, chosen before JAX starts (this module imports no JAX).

``import jmpc`` changes no global state. The ``jmpc`` command line calls
:func:`configure` (``command_line=True``) before it imports JAX; a script or notebook that wants the
same calls it itself, first::

    import jmpc.runtime
    jmpc.runtime.configure(host_devices="auto")     # before `import jax`
    import jax

CPU cores as XLA host devices:

XLA on CPU runs each small batched matmul of a vmapped MLP fit or closed loop on one thread, so a
2-core machine does batch work at one core's speed. Exposing the cores as XLA host devices
(``--xla_force_host_platform_device_count``) lets :func:`jmpc.parallel.sharded_vmap` split the
batch axis (surrogate members, lanes) over them: the 40-member surrogate fit of the Table 6.1
workload goes from 2.7 s to 1.8 s per epoch on 2 cores (docs/results/speed.md).

Policy of :func:`configure`, acting only if JAX is not imported yet and ``XLA_FLAGS`` does not
already set the count: ``JMPC_HOST_DEVICES=N`` (N >= 1) or ``auto`` (= usable cores) wins over the
argument; the command line's default is ``auto``.

The ``jmpc`` command line also keeps JAX's persistent compilation cache (:func:`use_compile_cache`),
so a second tuning run of the same structures loads its executables instead of compiling them, and
adds jmpc's XLA flag defaults (:func:`use_xla_defaults`), which shorten GPU compilation.
"""
from __future__ import annotations

import os
import sys

FLAG = "--xla_force_host_platform_device_count"


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (macOS)
        return os.cpu_count() or 1


def use_host_devices(default: str = "1") -> int | None:
    """Set the XLA host device count from ``JMPC_HOST_DEVICES`` (or ``default``); returns it or None.

    Does nothing (None) once JAX is imported or when ``XLA_FLAGS`` already names the count.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "jax" in sys.modules or FLAG in flags:
        return None
    want = os.environ.get("JMPC_HOST_DEVICES", default).strip().lower()
    try:
        n = usable_cores() if want == "auto" else int(want)
    except ValueError:
        n = 0
    if n < 1:
        msg = f"JMPC_HOST_DEVICES must be a positive integer or 'auto', got {want!r}"
        raise ValueError(msg)
    if n > 1:
        os.environ["XLA_FLAGS"] = f"{flags} {FLAG}={n}".strip()
    return n


CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"
MIN_COMPILE_ENV, MIN_COMPILE_SECS = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5"   # JAX's default: 1 s
OFF = ("0", "off", "no", "false")   # values of a JMPC_* switch that turn it off


def use_compile_cache(default_on: bool) -> str | None:
    """Point JAX's persistent compilation cache at a directory before JAX starts; returns it or None.

    ``JMPC_COMPILE_CACHE``: ``0``/``off`` disables it, ``1``/``on`` enables it at the default place,
    any other value is the directory; unset means ``default_on`` (True for the ``jmpc`` command
    line). The default place is ``$XDG_CACHE_HOME/jmpc/xla`` (``~/.cache/jmpc/xla``), capped at
    2 GB (JAX evicts the least recently used entries); programs that compile in 0.5 s or more are
    kept. An explicit ``JAX_COMPILATION_CACHE_DIR``
    always wins, and nothing changes once JAX is imported.
    """
    if "jax" in sys.modules:
        return None
    if os.environ.get(CACHE_ENV):
        return os.environ[CACHE_ENV]
    want = os.environ.get("JMPC_COMPILE_CACHE", "").strip()
    if want.lower() in OFF or (not want and not default_on):
        return None
    if want and want.lower() not in ("1", "on", "yes", "true"):
        path = os.path.expanduser(want)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        path = os.path.join(base, "jmpc", "xla")
    os.environ[CACHE_ENV] = path
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(2 * 1024 ** 3))
    os.environ.setdefault(MIN_COMPILE_ENV, MIN_COMPILE_SECS)
    return path


def worker_cache_env() -> tuple[dict, str | None]:
    """Environment for the tuner's worker processes: JAX's persistent compilation cache.

    A worker killed at a trial's time limit is replaced by a fresh process, which would compile
    every structure again; with the cache it loads them. The cache is this process's (an explicit
    ``JAX_COMPILATION_CACHE_DIR``, the one :func:`use_compile_cache` set, or
    ``jax.config.jax_compilation_cache_dir``), else a private temporary directory for the pool's
    lifetime. ``JMPC_COMPILE_CACHE=0`` turns it off.

    Returns:
      (variables to set in each worker, the temporary directory the caller removes, or None).
    """
    want = os.environ.get("JMPC_COMPILE_CACHE", "").strip().lower()
    if want in OFF:
        return {}, None
    path = os.environ.get(CACHE_ENV)
    if not path and "jax" in sys.modules:
        path = getattr(sys.modules["jax"].config, "jax_compilation_cache_dir", None)
    tmp = None
    if not path:
        import tempfile

        path = tmp = tempfile.mkdtemp(prefix="jmpc-xla-")
    return {CACHE_ENV: path, MIN_COMPILE_ENV: os.environ.get(MIN_COMPILE_ENV, MIN_COMPILE_SECS)}, tmp


#: XLA flags jmpc adds (unless XLA_FLAGS already names the flag). Triton GEMM fusions cost more to
#: compile than the tiny matmuls of MPC and SysID gain from them: on an H200 the surrogate fit of
#: the Table 6.1 workload compiled in 3.8 s instead of 6.4 s and ran 0.48 s instead of 0.41 s; W1
#: cold went from 19.8 s to 15.2 s (benchmarks/xla_flags.py, docs/results/speed.md). GPU-only flags:
#: a CPU build of XLA accepts and ignores them.
XLA_DEFAULTS = ("--xla_gpu_enable_triton_gemm=false",)


def use_xla_defaults(default_on: bool) -> list[str]:
    """Append :data:`XLA_DEFAULTS` to ``XLA_FLAGS`` before JAX starts; returns the flags added.

    ``JMPC_XLA_DEFAULTS=0`` turns it off, ``1`` on; unset means ``default_on`` (True for the
    ``jmpc`` command line and the benchmark scripts). A flag already in ``XLA_FLAGS`` keeps the
    user's value.
    """
    if "jax" in sys.modules:
        return []
    want = os.environ.get("JMPC_XLA_DEFAULTS", "").strip().lower()
    if want in OFF or (not want and not default_on):
        return []
    flags = os.environ.get("XLA_FLAGS", "")
    added = [f for f in XLA_DEFAULTS if f.split("=")[0] not in flags]
    if added:
        os.environ["XLA_FLAGS"] = " ".join([flags, *added]).strip()
    return added


def configure(host_devices: str | int | None = None, compile_cache: bool = False, xla_defaults: bool = False,
              command_line: bool = False) -> None:
    """Apply jmpc's process settings before JAX starts (a no-op once JAX is imported).

    Args:
      host_devices: XLA host device count (``"auto"`` = usable cores); None: ``"auto"`` for the
        command line, else one device. ``JMPC_HOST_DEVICES`` overrides it.
      compile_cache: keep JAX's persistent compilation cache (:func:`use_compile_cache`).
      xla_defaults: add :data:`XLA_DEFAULTS` (:func:`use_xla_defaults`).
      command_line: the ``jmpc`` entry point's defaults: all three on.
    Raises:
      ValueError: a bad ``JMPC_HOST_DEVICES``.
    """
    default = str(host_devices) if host_devices is not None else ("auto" if command_line else "1")
    use_host_devices(default)
    use_compile_cache(default_on=compile_cache or command_line)
    use_xla_defaults(default_on=xla_defaults or command_line)
