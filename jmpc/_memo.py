"""Bounded memoisation for factories whose results own compiled XLA programs.

Factories are memoised so that configurations of one structure get the same function objects
(one compilation, one population fit). Unbounded, such a cache keeps every program it ever built
alive. On Linux each XLA CPU executable maps its code into the process in many pieces (a sparse
GP fit: about 710 memory mappings, counted in ``/proc/self/maps``; ``benchmarks/mappings.py``,
docs/results/mappings.json), and the kernel caps a
process's mappings (``vm.max_map_count``, 65530 by default); past the cap LLVM fails with
"Cannot allocate memory". A 100-trial SysID tuning of the unpadded GP (one structure per inducing
count) died that way at trial 69, with 20 GB of memory free. Evicting a factory's result frees its
programs once nothing else holds them; a structure that comes back later compiles again.
"""
from __future__ import annotations

import functools

#: how many results each memoised program factory keeps (least recently used go first)
PROGRAMS_KEPT = 16


def programs(fn):
    """``functools.lru_cache`` with :data:`PROGRAMS_KEPT` entries, for a factory of compiled programs."""
    return functools.lru_cache(maxsize=PROGRAMS_KEPT)(fn)


MAPS, MAP_CAP = "/proc/self/maps", "/proc/sys/vm/max_map_count"


def mappings() -> tuple[int, int] | None:
    """(memory mappings this process holds, the kernel's cap on them), or None off Linux."""
    try:
        with open(MAPS) as f:
            held = sum(1 for _ in f)
        with open(MAP_CAP) as f:
            cap = int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return held, cap


def relieve_mappings(fraction: float = 0.75) -> bool:
    """Drop every compiled program (``jax.clear_caches()``) once this process holds more than
    ``fraction`` of its allowed memory mappings; returns whether it did.

    JAX's own caches keep some programs past our bounded memos (a model structure scored by
    ``jmpc.sysid.rollout_rmse`` keeps about 70 mappings until ``jax.clear_caches()``;
    ``benchmarks/mappings.py``), so a
    long run over many structures would still creep towards the cap. The tuner calls this between
    trials: the programs still in use compile again once, which beats LLVM failing mid-run.
    """
    got = mappings()
    if got is None or got[0] <= fraction * got[1]:
        return False
    import jax

    jax.clear_caches()
    return True
