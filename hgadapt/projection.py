"""Smoothed parameter projection (Pomet and Praly), Khalil (1996) eqs. (14)-(15).

Started in Omega, the continuous-time law theta_hat' = Proj(theta_hat, phi) keeps
theta_hat in Omega_delta and satisfies

    theta_tilde^T Gamma^-1 (Proj(theta_hat, phi) - Gamma phi) <= 0   for theta in Omega,

which is what makes V' <= -e^T Q e.  These functions are per-step code: plain
Python floats and lists, no numpy.
"""

from __future__ import annotations

__all__ = ["proj_hypercube", "proj_ball", "make_projection"]


def proj_hypercube(theta_hat, phi, gamma, lower, upper, delta):
    """Eq. (15): the smoothed projection on a hypercube with Gamma = diag(gamma).

    Parameters
    ----------
    theta_hat, phi, gamma, lower, upper : sequence of float, length p
    delta : float

    Returns
    -------
    list of float
        Proj(theta_hat, phi); its i-th entry is gamma_i phi_i scaled by
        ``1 + (b_i - th_i)/delta`` when th_i > b_i and phi_i > 0, by
        ``1 + (th_i - a_i)/delta`` when th_i < a_i and phi_i < 0.
    active : bool
        Some entry was scaled (theta_hat outside Omega and phi pushing it out).
    """
    out = []
    active = False
    for th, ph, gm, a, b in zip(theta_hat, phi, gamma, lower, upper):
        gp = gm * ph
        if th > b and ph > 0.0:
            gp *= 1.0 + (b - th) / delta
            active = True
        elif th < a and ph < 0.0:
            gp *= 1.0 + (th - a) / delta
            active = True
        out.append(gp)
    return out, active


def proj_ball(theta_hat, phi, gamma, k, delta):
    """Eq. (14), standard form (reconstructed: the scan lost it): projection on {th^T th <= k}.

    Parameters
    ----------
    theta_hat, phi : sequence of float, length p
    gamma : list of lists, p x p, symmetric positive definite
    k, delta : float

    Returns
    -------
    list of float
        Gamma phi when th^T th <= k or th^T Gamma phi <= 0, else
        Gamma phi - ((th^T th - k) / (delta th^T Gamma th)) (th^T Gamma phi) Gamma th.
    active : bool
        The second case.
    """
    p = len(theta_hat)
    gphi = [sum(gamma[i][j] * phi[j] for j in range(p)) for i in range(p)]
    r2 = sum(t * t for t in theta_hat)
    th_gphi = sum(t * v for t, v in zip(theta_hat, gphi))
    if r2 <= k or th_gphi <= 0.0:
        return gphi, False
    gth = [sum(gamma[i][j] * theta_hat[j] for j in range(p)) for i in range(p)]
    th_gth = sum(t * v for t, v in zip(theta_hat, gth))
    c = (r2 - k) / (delta * th_gth) * th_gphi
    return [a - c * b for a, b in zip(gphi, gth)], True


def make_projection(omega, gamma):
    """A closure ``proj(theta_hat, phi) -> (list, active)`` for a parameter set and a gain.

    Parameters
    ----------
    omega : Hypercube or Ball
    gamma : array_like, p x p
        Must be diagonal for the hypercube (eq. 15 is stated for diagonal Gamma).
    """
    g = [[float(v) for v in row] for row in gamma]
    if omega.kind == "hypercube":
        diag = [g[i][i] for i in range(len(g))]
        lower, upper, delta = list(omega.lower), list(omega.upper), omega.delta

        def proj(theta_hat, phi):
            return proj_hypercube(theta_hat, phi, diag, lower, upper, delta)
    else:
        k, delta = omega.k, omega.delta

        def proj(theta_hat, phi):
            return proj_ball(theta_hat, phi, g, k, delta)
    return proj
