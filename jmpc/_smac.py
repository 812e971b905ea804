"""Small shims around SMAC3 used by both tuners (jmpc.tune and jmpc.sysid.tuning)."""
from __future__ import annotations

import warnings


def ask(smac):
    """``smac.ask()`` without SMAC 2.4's stray numpy warnings ("Mean of empty slice", then
    "invalid value encountered in scalar divide"): its local search averages an empty list of
    timings for a debug log line. Harmless, but it reached the user's terminal mid-run."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Mean of empty slice", category=RuntimeWarning)
        warnings.filterwarnings("ignore", message="invalid value encountered in scalar divide",
                                category=RuntimeWarning)
        return smac.ask()
