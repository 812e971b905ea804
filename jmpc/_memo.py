"""Bounded memoisation for factories whose results own compiled XLA programs.

Factories are memoised so that configurations of one structure get the same function objects
(one compilation, one population fit). Unbounded, such a cache keeps every program it ever built
alive. On Linux each XLA CPU executable maps its code into the process in many pieces (a sparse
GP fit: about 720 memory mappings, counted in ``/proc/self/maps``), and the kernel caps a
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
