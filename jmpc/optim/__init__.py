"""Horizon optimizers behind one interface (:mod:`jmpc.optim.base`): LQR, iLQR, MPPI, and (when
present) direct transcription and QP-MPC. Importing registers each as an optimizer component.

Example::

    from jmpc import optim
    solver = optim.ilqr(horizon=20, maxiter=3)
"""
from jmpc.optim.base import RESULT, Problem, ProblemParams, Requirements, Solver, shift_plan
from jmpc.optim.ilqr import ILQRState, ilqr
from jmpc.optim.lqr import LQRState, dare, lqr
from jmpc.optim.mppi import MPPIState, mppi, mppi_params

__all__ = ["RESULT", "Problem", "ProblemParams", "Requirements", "Solver", "shift_plan",
           "ILQRState", "ilqr", "LQRState", "dare", "lqr", "MPPIState", "mppi", "mppi_params"]

try:  # QP-MPC (OSQP); registers "qp"
    from jmpc.optim.qp import qp, tracking_cost  # noqa: F401
    __all__ += ["qp", "tracking_cost"]
except ModuleNotFoundError as _e:  # pragma: no cover - only while the module does not exist
    if _e.name != "jmpc.optim.qp":
        raise
try:  # direct transcription; registers "dt"
    from jmpc.optim.transcription import transcription  # noqa: F401
    __all__ += ["transcription"]
except ModuleNotFoundError as _e:  # pragma: no cover
    if _e.name != "jmpc.optim.transcription":
        raise
