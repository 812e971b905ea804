"""Horizon optimizers behind one interface (:mod:`jmpc.optim.base`): LQR, iLQR, MPPI, direct
transcription and QP-MPC. Each module exports its tuning ``COMPONENT`` for the catalog in :mod:`jmpc.tune`.

Example::

    from jmpc import optim
    solver = optim.ilqr(horizon=20, maxiter=3)
"""
from jmpc.optim.base import RESULT, Problem, ProblemParams, Requirements, Solver, shift_plan
from jmpc.optim.ilqr import ILQRState, ilqr
from jmpc.optim.lqr import LQRState, dare, lqr
from jmpc.optim.mppi import MPPIState, mppi, mppi_params
from jmpc.optim.qp import qp, tracking_cost
from jmpc.optim.transcription import transcription

__all__ = ["RESULT", "Problem", "ProblemParams", "Requirements", "Solver", "shift_plan",
           "ILQRState", "ilqr", "LQRState", "dare", "lqr", "MPPIState", "mppi", "mppi_params",
           "qp", "tracking_cost", "transcription"]
