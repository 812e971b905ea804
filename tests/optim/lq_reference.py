"""Closed-form finite-horizon LQ optimum by stacking (NumPy least squares), an independent reference.

min_U sum_{t<H} (x_t-g)^T Q (x_t-g) + u_t^T R u_t + (x_H-g)^T F (x_H-g),  x_{t+1} = A x_t + B u_t.
"""
import numpy as np
from scipy.optimize import minimize


def stack(A, B, x0, H):
    n, m = B.shape
    Sx = np.zeros(((H + 1) * n, n))
    Su = np.zeros(((H + 1) * n, H * m))
    P = np.eye(n)
    for t in range(H + 1):
        Sx[t * n:(t + 1) * n] = P
        P = A @ P
    for t in range(1, H + 1):
        for s in range(t):
            Su[t * n:(t + 1) * n, s * m:(s + 1) * m] = np.linalg.matrix_power(A, t - 1 - s) @ B
    return Sx, Su


def _weights(Q, F, R, H):
    n = len(Q)
    W = np.diag(np.concatenate([np.tile(Q, H), F]))
    return W, np.diag(np.tile(R, H))


def lq_optimum(A, B, Q, F, R, goal, x0, H):
    """U* (H, m) of the unconstrained problem (Q, F, R diagonals)."""
    Sx, Su = stack(A, B, x0, H)
    W, Rb = _weights(Q, F, R, H)
    r = Sx @ x0 - np.tile(goal, H + 1)
    U = np.linalg.solve(Su.T @ W @ Su + Rb, -Su.T @ W @ r)
    return U.reshape(H, -1)


def lq_cost(A, B, Q, F, R, goal, x0, U):
    H = U.shape[0]
    Sx, Su = stack(A, B, x0, H)
    W, Rb = _weights(Q, F, R, H)
    e = Sx @ x0 + Su @ U.reshape(-1) - np.tile(goal, H + 1)
    return e @ W @ e + U.reshape(-1) @ Rb @ U.reshape(-1)


def lq_box_optimum(A, B, Q, F, R, goal, x0, H, lo, hi):
    """U* of the box-constrained problem by SciPy L-BFGS-B (tight tolerances)."""
    m = B.shape[1]
    Sx, Su = stack(A, B, x0, H)
    W, Rb = _weights(Q, F, R, H)
    r = Sx @ x0 - np.tile(goal, H + 1)
    Hm, g = 2 * (Su.T @ W @ Su + Rb), 2 * Su.T @ W @ r
    res = minimize(lambda u: 0.5 * u @ Hm @ u + g @ u, np.zeros(H * m), jac=lambda u: Hm @ u + g,
                   method="L-BFGS-B", bounds=[(lo, hi)] * (H * m), options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000})
    return res.x.reshape(H, m)
