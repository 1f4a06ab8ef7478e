"""The certainty-equivalence control and adaptation laws, eqs. (11), (12), (16), saturated as in (18)-(19).

    psi = [ -K e + y_r^(n) - f0(x, z) - th^T f(x, z) ] / (g0 + th^T g),      x = e + Y_r
    phi = 2 (e^T P b) [ f(x, z) + g psi ]
    v = S sat(psi / S),   theta_hat' = Proj(theta_hat, phi_s),   phi_s,i = S_i sat(phi_i / S_i)

This module is the single implementation of those equations: the
continuous-time simulator, the sampled controller (and through it the FMU) and
the design's saturation-level search all call it.  Per-step code: plain floats.
"""

from __future__ import annotations

import math
from operator import add as _add, mul as _mul

from .projection import make_projection

__all__ = ["ControlLaw", "sat"]


def sat(s):
    """sat(s) = clip(s, -1, 1)."""
    return -1.0 if s < -1.0 else (1.0 if s > 1.0 else s)


class ControlLaw:
    """psi, phi and their saturated versions for one design.

    Parameters
    ----------
    plant : IOPlant
    K : sequence of float, length n
        State-feedback gain, A - b K Hurwitz.
    Pb : sequence of float, length n
        The last column of P (P b with b = e_n).
    S : float or None
        Saturation level of psi; None means unsaturated.
    S_i : sequence of float or None
        Saturation levels of phi_1..phi_p; None means unsaturated.
    gamma : array_like, p x p
        Adaptation gain Gamma.
    adapt : sequence of bool, length p, optional
        Which parameters are adapted; a parameter that is not has theta_hat_i' = 0.
    """

    def __init__(self, plant, K, Pb, S, S_i, gamma, adapt=None):
        self.plant = plant
        self.n, self.m, self.p = plant.n, plant.m, plant.p
        self.K = [float(k) for k in K]
        self.Pb = [float(v) for v in Pb]
        self.S = None if S is None else float(S)
        self.S_i = None if S_i is None else [float(s) for s in S_i]
        self.f0, self.f = plant.f0, plant.f
        self.g0, self.g = plant.g0, list(plant.g)
        self.adapt = [True] * self.p if adapt is None else [bool(a) for a in adapt]
        self.gamma = [[float(v) for v in row] for row in gamma]
        self.proj = make_projection(plant.omega, self.gamma)
        self._adapt_all = all(self.adapt)

    def psi_phi(self, e, z, yR, th):
        """Unsaturated psi (float) and phi (list of p floats) at one point.

        Parameters
        ----------
        e : list of n floats, tracking error [e_1 .. e_n] (or its estimate)
        z : list of m floats, integrator states [u .. u^(m-1)]
        yR : list of n + 1 floats, [y_r .. y_r^(n)]
        th : list of p floats, theta_hat
        """
        x = list(map(_add, e, yR))
        fv = self.f(x, z)
        num = yR[self.n] - self.f0(x, z) - sum(map(_mul, self.K, e)) - sum(map(_mul, th, fv))
        psi = num / (self.g0 + sum(map(_mul, th, self.g)))
        two_ePb = 2.0 * sum(map(_mul, e, self.Pb))
        phi = [two_ePb * (fi + gi * psi) for fi, gi in zip(fv, self.g)]
        return psi, phi

    def evaluate(self, e, z, yR, th):
        """Saturated control and adaptation at one point.

        Returns
        -------
        v : float
            S sat(psi/S) (psi itself when S is None).
        theta_dot : list of p floats
            Proj(theta_hat, phi_s), zero for parameters that are not adapted.
        v_saturated : bool
            |psi| > S.
        phi_saturated : bool
            Some |phi_i| > S_i.
        projecting : bool
            The projection changed some component (theta_hat outside Omega, pushing out).
        """
        psi, phi = self.psi_phi(e, z, yR, th)
        isfinite = math.isfinite
        if not (isfinite(psi) and all(map(isfinite, phi))):
            # Let NaN through to the caller's checks; never let it pretend to be saturated.
            return psi, [float("nan")] * self.p, False, False, False
        v_sat = False
        S = self.S
        if S is not None and (psi > S or psi < -S):
            psi = S if psi > 0 else -S
            v_sat = True
        phi_sat = False
        if self.S_i is not None:
            for i, Si in enumerate(self.S_i):
                if phi[i] > Si or phi[i] < -Si:
                    phi[i] = Si if phi[i] > 0 else -Si
                    phi_sat = True
        thdot, projecting = self.proj(th, phi)
        if not self._adapt_all:
            thdot = [t if a else 0.0 for t, a in zip(thdot, self.adapt)]
        return psi, thdot, v_sat, phi_sat, projecting
