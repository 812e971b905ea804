"""pysindy fitted independently of jmpc's fit wrapper (same library, same data): the reference
the SINDy tests compare jmpc's predictions with (imported as ``sindy_reference``)."""
import warnings

import numpy as np
import pysindy as ps

from jmpc.sysid.sindy import Library, pysindy_library


def pysindy_reference(ds, cfg, threshold):
    """A ``ps.DiscreteSINDy`` with STLSQ(``threshold``) on the library ``cfg`` chooses, fitted on ``ds``."""
    lib = Library(ds.n, ds.m, cfg.get("polydegree", 2) if cfg.get("usepolybasis") else 1,
                  cfg.get("trigfreq", 1) if cfg.get("usetrigbasis") else 0,
                  bool(cfg.get("triginteraction", True)) and bool(cfg.get("usetrigbasis")))
    xs = [ds.x[i] for i in range(ds.num_trajectories)]
    us = [np.concatenate([ds.u[i], ds.u[i, -1:]]) for i in range(ds.num_trajectories)]
    model = ps.DiscreteSINDy(feature_library=pysindy_library(lib), optimizer=ps.STLSQ(threshold=threshold))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(xs, t=1.0, u=us)
    return model
