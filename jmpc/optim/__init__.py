"""Optimizers: one file per solver (LQR, iLQR, MPPI, direct transcription, QP-MPC)."""
from jmpc.optim.qp import qp, tracking_cost
from jmpc.optim.transcription import transcription
