"""An independent NumPy implementation of the synthetic soft arm's documented equations
(docs/softarm.md, eqs. 1-4), written from the document: loops, explicit Euler-free exact
exponentials for eq. 2-3, and the marker positions by numerical quadrature of the heading
(eq. 4 as an integral), not the closed-form chord the JAX plant uses."""
import numpy as np


def valves(u):
    return (np.asarray(u) > 0.5).astype(float)


def pressure_step(c, p, v):
    out = np.empty(4)
    for j in range(4):
        i, o = v[2 * j], v[2 * j + 1]
        # dp/dt = a_in i (P_s - p) - a_out o p - a_leak p  =  -lam p + b
        lam = c["a_in"] * i + c["a_out"] * o + c["a_leak"]
        b = c["a_in"] * i * c["p_supply"]
        out[j] = b / lam + (p[j] - b / lam) * np.exp(-lam * c["dt"])
    return out


def shape_target(c, p):
    kappa = np.array([c["kappa_max"][k] * np.tanh((p[2 * k] - p[2 * k + 1]) / c["p_bend"]) for k in range(2)])
    length = np.array([c["length"][k] * (1 + c["elong"] * (p[2 * k] + p[2 * k + 1]) / (2 * c["p_supply"]))
                       for k in range(2)])
    return kappa, length


def markers(kappa, length, n_quad=4000):
    """Markers by integrating (sin theta(s), cos theta(s)) ds with the midpoint rule."""
    pts = [np.zeros(2)]
    for i in range(1, 11):
        # arc length of marker i
        s_end = length[0] * i / 5 if i <= 5 else length[0] + length[1] * (i - 5) / 5
        ds = s_end / n_quad
        s = (np.arange(n_quad) + 0.5) * ds
        theta = np.where(s <= length[0], kappa[0] * s, kappa[0] * length[0] + kappa[1] * (s - length[0]))
        pts.append(np.array([np.sum(np.sin(theta)) * ds, np.sum(np.cos(theta)) * ds]))
    return np.stack(pts)


def simulate(c, p0, kappa0, length0, us, dead=1):
    """Noise-free plant: valve command u_t acts during step t + dead; returns the clean
    observations (T, 26) after each step."""
    p, kappa, length = np.array(p0, float), np.array(kappa0, float), np.array(length0, float)
    queue = [np.zeros(8)] * dead
    out = []
    alpha = np.exp(-c["dt"] / c["tau"])
    for u in us:
        applied = valves(queue[0])
        queue = queue[1:] + [valves(u)]
        p = pressure_step(c, p, applied)
        ks, ls = shape_target(c, p)
        kappa = ks + (kappa - ks) * alpha
        length = ls + (length - ls) * alpha
        out.append(np.concatenate([markers(kappa, length).reshape(-1), p]))
    return np.stack(out)
