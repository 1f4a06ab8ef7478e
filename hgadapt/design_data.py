"""A design as plain data: the numbers a sampled controller needs, checked, in and out of JSON.

:class:`hgadapt.design.Design` is the full design (P, the sets, c1..c4, the
saturation-level search, provenance) and needs numpy and scipy.  The sampled
controller, and the controller FMU that runs it, need only K, P b, the
saturation levels, Gamma, the observer polynomial, epsilon, the adaptation
switches and the initial estimate, next to the plant's functions.  This module
holds those numbers with the checks that an FMU applies to its parameters, and
builds the one :class:`~hgadapt.control_law.ControlLaw` and
:class:`~hgadapt.observer.ObserverDiscretization` from them.  Plain Python only.

JSON keys (``to_dict``): ``n``, ``m``, ``p``, ``K``, ``Pb``, ``S``, ``S_i``,
``Gamma`` (p x p), ``alpha``, ``epsilon``, ``adapt``, ``theta_hat0``, ``omega``
(the parameter set's ``to_dict``), ``param_names``, ``name``.
"""

from __future__ import annotations

import math

from .control_law import ControlLaw
from .errors import DesignError
from .observer import ObserverDiscretization, check_alpha
from .parameter_set import parameter_set_from_dict

__all__ = ["DesignData", "PlantSizes", "check_positive", "check_gamma"]


class PlantSizes:
    """n, m and p of ``self.plant`` (shared by Design and DesignData)."""

    @property
    def n(self):
        return self.plant.n

    @property
    def m(self):
        return self.plant.m

    @property
    def p(self):
        return self.plant.p


def check_positive(name, value):
    """``float(value)``, or a DesignError naming ``name`` unless it is finite and > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DesignError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise DesignError(f"{name} = {v!r} is refused: it must be finite and > 0")
    return v


def check_gamma(gamma, p):
    """Gamma as p rows of floats; a DesignError unless it is symmetric positive definite."""
    try:
        G = [[float(v) for v in row] for row in gamma]
    except (TypeError, ValueError):
        raise DesignError(f"Gamma must be a {p} x {p} matrix of numbers, got {gamma!r}") from None
    if len(G) != p or any(len(r) != p for r in G):
        raise DesignError(f"Gamma must be {p} x {p}, got {len(G)} rows")
    for i in range(p):
        check_positive(f"gamma_{i + 1}", G[i][i])      # the adaptation gains, by name
    for i in range(p):
        for j in range(p):
            if not math.isfinite(G[i][j]):
                raise DesignError(f"Gamma[{i + 1}][{j + 1}] = {G[i][j]} is not finite")
            if abs(G[i][j] - G[j][i]) > 1e-12 * max(1.0, abs(G[i][j])):
                raise DesignError("Gamma must be symmetric")
    # Cholesky: positive definite iff every pivot is > 0.
    L = [[0.0] * p for _ in range(p)]
    for i in range(p):
        for j in range(i + 1):
            acc = G[i][j] - sum(L[i][k] * L[j][k] for k in range(j))
            if i == j:
                if acc <= 0.0:
                    raise DesignError(
                        f"Gamma is not positive definite (adaptation gain gamma_{i + 1} = {G[i][i]!r}); "
                        "every adaptation gain must be > 0")
                L[i][i] = math.sqrt(acc)
            else:
                L[i][j] = acc / L[j][j]
    return G


class DesignData(PlantSizes):
    """The numbers of one design that the sampled controller uses.

    Parameters
    ----------
    plant : IOPlant
        Supplies f0, f, g0, g and Omega.
    K, Pb : sequence of float, length n
    S : float
    S_i : sequence of float, length p
    gamma : p x p nested sequence
    alpha : sequence of float, length n
    epsilon : float
    adapt : sequence of bool, length p
    theta_hat0 : sequence of float, length p
        Must lie in Omega.
    name : str

    Raises
    ------
    DesignError
        Naming the offending number: epsilon, S or an S_i that is not > 0, a
        Gamma that is not positive definite, theta_hat0 outside Omega, wrong lengths.
    """

    def __init__(self, plant, K, Pb, S, S_i, gamma, alpha, epsilon, adapt, theta_hat0, name=None):
        self.plant = plant
        n, p = plant.n, plant.p
        self.name = name or plant.name
        self.K = _vector("K", K, n)
        self.Pb = _vector("Pb", Pb, n)
        self.S = check_positive("S", S)
        self.S_i = [check_positive(f"S_{i + 1}", v) for i, v in enumerate(_vector("S_i", S_i, p))]
        self.gamma = check_gamma(gamma, p)
        self.alpha = check_alpha(alpha, n)
        self.epsilon = check_positive("epsilon", epsilon)
        a = list(adapt)
        if len(a) != p:
            raise DesignError(f"adapt needs {p} entries, got {len(a)}")
        self.adapt = [bool(v) for v in a]
        th = _vector("theta_hat0", theta_hat0, p)
        if not plant.omega.contains(th, tol=1e-12):
            raise DesignError(f"theta_hat0 = {th} is refused: it lies outside Omega {plant.omega.to_dict()}; "
                              "start the estimate inside Omega")
        self.theta_hat0 = th

    @classmethod
    def from_design(cls, design):
        """The data of a :class:`hgadapt.design.Design`."""
        return cls(design.plant, design.K, design.Pb, design.S, design.S_i,
                   [[float(v) for v in row] for row in design.gamma], design.alpha, design.epsilon,
                   design.adapt, design.theta_hat0)

    def law(self, saturate=True, adapt=None):
        """The :class:`ControlLaw` of this design (saturated unless ``saturate`` is False)."""
        return ControlLaw(self.plant, self.K, self.Pb, self.S if saturate else None,
                          self.S_i if saturate else None, self.gamma,
                          self.adapt if adapt is None else adapt)

    def observer(self, T, method="forward_euler", epsilon=None):
        """The discrete observer for sampling period T."""
        return ObserverDiscretization(self.alpha, self.epsilon if epsilon is None else epsilon, T, method)

    def to_dict(self):
        return {"name": self.name, "n": self.n, "m": self.m, "p": self.p, "K": list(self.K),
                "Pb": list(self.Pb), "S": self.S, "S_i": list(self.S_i),
                "Gamma": [list(r) for r in self.gamma], "alpha": list(self.alpha),
                "epsilon": self.epsilon, "adapt": list(self.adapt),
                "theta_hat0": list(self.theta_hat0), "omega": self.plant.omega.to_dict(),
                "param_names": list(self.plant.param_names)}

    @classmethod
    def from_dict(cls, data, plant):
        """Rebuild from :meth:`to_dict`, checking that ``plant`` is the plant it was made for."""
        for key in ("n", "m", "p"):
            if int(data[key]) != getattr(plant, key):
                raise DesignError(
                    f"the design data has {key} = {data[key]} but the plant {plant.name!r} has "
                    f"{key} = {getattr(plant, key)}: the data belongs to another plant")
        om = parameter_set_from_dict(data["omega"])
        if om.to_dict() != plant.omega.to_dict():
            raise DesignError(f"the design data's Omega {om.to_dict()} differs from the plant's "
                              f"{plant.omega.to_dict()}")
        return cls(plant, data["K"], data["Pb"], data["S"], data["S_i"], data["Gamma"], data["alpha"],
                   data["epsilon"], data["adapt"], data["theta_hat0"], name=data.get("name"))


def _vector(name, values, size):
    try:
        v = [float(x) for x in values]
    except (TypeError, ValueError):
        raise DesignError(f"{name} must be {size} numbers, got {values!r}") from None
    if len(v) != size:
        raise DesignError(f"{name} needs {size} entries, got {len(v)}")
    if not all(math.isfinite(x) for x in v):
        raise DesignError(f"{name} must be finite, got {v}")
    return v
