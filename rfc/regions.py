"""Region functions, potentials, their gradients and the weight w (eq. 10–21, 23).

The functions are numba-compiled so that the controller kernel can call them on
its hot path; :class:`ImageRegions` and :class:`CartesianBox` hold validated
parameters and give the same quantities for plain Python use (tests, plots,
the Lyapunov monitor).

Notation per feature, image axis c ∈ {h, v} (the spec's section 4):

* (10) external region  f_E(x)  = Σ_c ((x_c − x_E,c)/a_c)^{n_E} − 1 ≤ 0
* (11) reference region f_Er(x) = Σ_c ((x_c − x_E,c)/(κ_E a_c))^{n_E} − 1 ≤ 0
* (12) P_E = k_xE/N² · u^N, u = min{0, [min(0, f_E)]^N − (κ_E^{n_E} − 1)^N}
* (13) task region f_T(x) = Σ_c (x_c − x_d,c)²/(x_b,c − x_d,c)² − 1 ≤ 0,
  with the four-part boundary x_b,c = x_b,c⁺ if x_c ≥ x_d,c else x_b,c⁻
* (14) P_T = k_T/N · (1 − [min(0, f_T)]^N)
* (19)–(21) Cartesian box f_C,j = (r_j − r_c,j)²/h_j² − 1 ≥ 0,
  P_C = k_p α_r/N Σ_j [max(0, f_C,j)]^N, Δε_r = Σ_j [max(0, f_C,j)]^{N−1} ∂f_C,j/∂r
* (23) w = σ(−f_Er/δ), σ(u) = 10u³ − 15u⁴ + 6u⁵ on [0, 1] (spec decision)

Image quantities are in image units (volts for the PSD camera), Cartesian ones in
metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .errors import ConfigError

# ---------------------------------------------------------------- compiled core


@njit(cache=True, fastmath=False)
def superellipse(x, centre, semi, n, grad):
    """f = Σ_c ((x_c − centre_c)/semi_c)^n − 1; writes ∂f/∂x into ``grad``. Eq. (10)/(11)."""
    f = -1.0
    for c in range(2):
        d = (x[c] - centre[c]) / semi[c]
        dn1 = d ** (n - 1)
        f += dn1 * d
        grad[c] = n * dn1 / semi[c]
    return f


@njit(cache=True)
def _superellipse_axis(xc, centre, semi, n):
    """One axis of :func:`superellipse`: ((x_c − centre)/semi)^n and its derivative (no array)."""
    d = (xc - centre) / semi
    dn1 = d ** (n - 1)
    return dn1 * d, n * dn1 / semi


@njit(cache=True)
def external_potential_s(x0, x1, xE0, xE1, a0, a1, nE, kappa, kxE, N):
    """:func:`external_potential` on scalars: (P_E, ∂P_E/∂x₀, ∂P_E/∂x₁). No array argument: numba increfs and
    decrefs each array a compiled function receives (an atomic operation each way), which dominated the
    law's kernels (docs/performance.md, "The law's kernels")."""
    t0, gf0 = _superellipse_axis(x0, xE0, a0, nE)
    t1, gf1 = _superellipse_axis(x1, xE1, a1, nE)
    fE = -1.0 + t0 + t1  # superellipse(x, xE, a, nE), without its gradient array
    m = min(0.0, fE)
    u = min(0.0, m ** N - (kappa ** nE - 1.0) ** N)
    if u == 0.0 or m == 0.0:
        g0 = 0.0
        g1 = 0.0
    else:
        s = kxE * u ** (N - 1) * m ** (N - 1)
        g0 = s * gf0
        g1 = s * gf1
    return kxE / (N * N) * u ** N, g0, g1


@njit(cache=True)
def external_potential(x, xE, a, nE, kappa, kxE, N, grad):
    """P_E of eq. (12); writes ∂P_E/∂x of eq. (17) into ``grad``; returns P_E."""
    P, grad[0], grad[1] = external_potential_s(x[0], x[1], xE[0], xE[1], a[0], a[1], nE, kappa, kxE, N)
    return P


@njit(cache=True)
def task_ratio_s(x0, x1, xd0, xd1, xp0, xp1, xm0, xm1):
    """:func:`task_ratio` on scalars (x, x_d, x_b⁺, x_b⁻ by component): (S₀, S₁)."""
    xb = xp0 if x0 >= xd0 else xm0
    S0 = (xb - x0) / (xb - xd0)
    xb = xp1 if x1 >= xd1 else xm1
    return S0, (xb - x1) / (xb - xd1)


@njit(cache=True)
def task_ratio(x, xd, xb_plus, xb_minus, S):
    """Per-axis boundary distance (x_b,c − x_d,c) of the four-part boundary (13).

    Writes the ratios S_c = (x_b,c − x_c)/(x_b,c − x_d,c) of eq. (24) into ``S`` and
    returns nothing; the boundary picked is x_b⁺ where x_c ≥ x_d,c, else x_b⁻.
    """
    S[0], S[1] = task_ratio_s(x[0], x[1], xd[0], xd[1], xb_plus[0], xb_plus[1], xb_minus[0], xb_minus[1])


@njit(cache=True)
def task_potential_s(x0, x1, xd0, xd1, xp0, xp1, xm0, xm1, kT, N):
    """:func:`task_potential` on scalars: (P_T, ∂P_T/∂x₀, ∂P_T/∂x₁)."""
    fT = -1.0
    xb = xp0 if x0 >= xd0 else xm0
    den = (xb - xd0) ** 2
    e = x0 - xd0
    fT += e * e / den
    g0 = 2.0 * e / den
    xb = xp1 if x1 >= xd1 else xm1
    den = (xb - xd1) ** 2
    e = x1 - xd1
    fT += e * e / den
    g1 = 2.0 * e / den
    m = min(0.0, fT)
    if m == 0.0:
        r0 = 0.0
        r1 = 0.0
    else:
        s = -kT * m ** (N - 1)
        r0 = s * g0
        r1 = s * g1
    return kT / N * (1.0 - m ** N), r0, r1


@njit(cache=True)
def task_potential(x, xd, xb_plus, xb_minus, kT, N, grad):
    """P_T of eq. (14); writes ∂P_T/∂x of eq. (18) into ``grad``; returns P_T."""
    P, grad[0], grad[1] = task_potential_s(x[0], x[1], xd[0], xd[1], xb_plus[0], xb_plus[1], xb_minus[0],
                                           xb_minus[1], kT, N)
    return P


@njit(cache=True)
def task_function(x, xd, xb_plus, xb_minus):
    """f_T of eq. (13) with the four-part boundary."""
    fT = -1.0
    for c in range(2):
        xb = xb_plus[c] if x[c] >= xd[c] else xb_minus[c]
        e = x[c] - xd[c]
        fT += e * e / (xb - xd[c]) ** 2
    return fT


@njit(cache=True)
def smoothstep5(u):
    """σ(u) of the spec's decision on (23) and its derivative σ'(u)."""
    if u <= 0.0:
        return 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0
    # σ(u) = 1 − σ(1 − u): evaluate the half nearer 0 so that σ stays ≤ 1 and
    # monotone in floating point just below u = 1
    v = u if u <= 0.5 else 1.0 - u
    v2 = v * v
    s = v2 * v * (10.0 - 15.0 * v + 6.0 * v2)
    ds = 30.0 * v2 * (1.0 - 2.0 * v + v2)
    return (s, ds) if u <= 0.5 else (1.0 - s, ds)


@njit(cache=True)
def weight_s(x0, x1, xE0, xE1, a0, a1, nE, kappa, delta):
    """:func:`weight` on scalars: (w, ∂w/∂x₀, ∂w/∂x₁)."""
    t0, gf0 = _superellipse_axis(x0, xE0, kappa * a0, nE)
    t1, gf1 = _superellipse_axis(x1, xE1, kappa * a1, nE)
    fEr = -1.0 + t0 + t1  # superellipse(x, xE, κ a, nE) without arrays
    w, dw = smoothstep5(-fEr / delta)
    return w, -dw / delta * gf0, -dw / delta * gf1


@njit(cache=True)
def weight(x, xE, a, nE, kappa, delta, grad):
    """w = σ(−f_Er(x)/δ) of (23); writes c = ∂w/∂x into ``grad``; returns w."""
    w, grad[0], grad[1] = weight_s(x[0], x[1], xE[0], xE[1], a[0], a[1], nE, kappa, delta)
    return w


@njit(cache=True)
def cartesian_potential(r, rc, half, mask, N, Ps, grad):
    """Σ_j ψ_j of (20) and Δε_r = Σ_j ∂ψ_j/∂r of (21), without k_p α_r.

    ``mask[j]`` is 1.0 for the constrained coordinates, 0.0 for the free ones.
    Per coordinate the paper's term is P_j = [max(0, f_C,j)]^N / N. With
    ``Ps[j] == 0`` that is ψ_j = P_j (the paper's potential, eq. 20). With
    ``Ps[j] > 0`` it is the *bounded* potential (spec 8.4 b)

        ψ_j = 2N P_s [(1 + P_j/P_s)^{1/(2N)} − 1],   ∂ψ_j/∂P_j = (1 + P_j/P_s)^{1/(2N) − 1},

    equal to P_j to first order near the box (P_j ≪ P_s) and growing linearly in
    the distance far from it, so that its gradient saturates (see
    :meth:`CartesianBox.saturated_gradient`). Writes Δε_r (3,) into ``grad`` and
    returns Σ_j ψ_j.
    """
    P = 0.0
    for j in range(3):
        grad[j] = 0.0
        if mask[j] != 0.0:
            on, pj, gj = cartesian_axis(r[j] - rc[j], half[j], N, Ps[j])
            if on:
                P += pj
                grad[j] = gj
    return P


@njit(cache=True)
def cartesian_axis(e, h, N, Ps):
    """One constrained coordinate of :func:`cartesian_potential` on scalars, e = r_j − r_c,j, h its half-width:
    (f_C,j > 0, ψ_j, ∂ψ_j/∂r_j) ((False, 0, 0) inside the box, where ψ_j adds nothing)."""
    f = e * e / (h * h) - 1.0
    if f > 0.0:
        fN1 = f ** (N - 1)
        Pj = fN1 * f / N
        gj = fN1 * 2.0 * e / (h * h)
        if Ps > 0.0:
            ratio = 1.0 + Pj / Ps
            b = ratio ** (1.0 / (2.0 * N))
            # b − 1 by expm1/log1p: near the box Pj/Ps ~ 1e-8 and 1 + Pj/Ps keeps only half its digits
            return True, 2.0 * N * Ps * np.expm1(np.log1p(Pj / Ps) / (2.0 * N)), gj * b / ratio
        return True, Pj, gj
    return False, 0.0, 0.0


# ---------------------------------------------------------------- boundary curves (for plots, checks, scene)


def superellipse_points(centre, semi, n: int, count: int = 256) -> np.ndarray:
    """(count, 2) points of Σ_c ((x_c − centre_c)/semi_c)^n = 1 (image units), closed loop.

    x(θ) = centre + semi ⊙ (sgn cos θ |cos θ|^{2/n}, sgn sin θ |sin θ|^{2/n}): the
    boundary of the external (10) or reference (11) region.
    """
    th = np.linspace(0.0, 2.0 * np.pi, count)
    c, s = np.cos(th), np.sin(th)
    e = 2.0 / n
    return np.stack([centre[0] + semi[0] * np.sign(c) * np.abs(c) ** e,
                     centre[1] + semi[1] * np.sign(s) * np.abs(s) ** e], axis=1)


def task_boundary_points(xd, xb_plus, xb_minus, count: int = 256) -> np.ndarray:
    """(count, 2) points of the four-part task boundary f_T = 0 of (13) about ``xd`` (2,),
    closed loop; for ``xd`` of shape (k, 2), the (k, count, 2) points about each."""
    th = np.linspace(0.0, 2.0 * np.pi, count)
    c, s = np.cos(th), np.sin(th)
    xd = np.asarray(xd, float)
    x0, x1 = xd[..., 0, None], xd[..., 1, None]
    su = np.where(c >= 0, xb_plus[0] - x0, x0 - xb_minus[0])
    sv = np.where(s >= 0, xb_plus[1] - x1, x1 - xb_minus[1])
    return np.stack([x0 + su * c, x1 + sv * s], axis=-1)


# ---------------------------------------------------------------- validated parameters


def _number(key: str, value, allowed: str) -> float:
    """float(value), or ConfigError naming the key when it is not a real number."""
    if isinstance(value, (bool, np.bool_)):
        raise ConfigError(key, value, allowed)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ConfigError(key, value, allowed) from None


def _even_int(key: str, value, minimum: int) -> int:
    allowed = f"an even integer >= {minimum}"
    v = _number(key, value, allowed)
    if not np.isfinite(v) or not v.is_integer() or int(v) % 2 or int(v) < minimum:
        raise ConfigError(key, value, allowed)
    return int(v)


def _positive(key: str, value) -> float:
    v = _number(key, value, "a finite number > 0")
    if not np.isfinite(v) or v <= 0.0:
        raise ConfigError(key, value, "a finite number > 0")
    return v


def _vec(key: str, value, n: int, positive: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(key, value, f"{n} finite numbers") from None
    if arr.size != n or not np.all(np.isfinite(arr)):
        raise ConfigError(key, value, f"{n} finite numbers")
    if positive and np.any(arr <= 0):
        raise ConfigError(key, value, f"{n} numbers > 0")
    return arr


@dataclass(frozen=True)
class ImageRegions:
    """External, reference and task regions of one image feature (eq. 10–18, 23).

    Args:
        x_E: centre of the external region (image units, 2).
        a: its semi-axes a_h, a_v (image units, 2, > 0).
        n_E: order of the external region function (even integer ≥ 2).
        kappa: κ_E, reference region = external region scaled by κ_E (0 < κ_E < 1).
        xb_plus, xb_minus: the four-part task boundary x_b⁺, x_b⁻ (image units, 2 each),
            with xb_minus < x_d < xb_plus on the whole trajectory.
        N: order of the potentials (even integer ≥ 4; C² only then).
        k_xE, k_T: gains of P_E and P_T (> 0).
        delta: δ of the weight w (0 < δ ≤ 1).
    """

    x_E: np.ndarray
    a: np.ndarray
    n_E: int
    kappa: float
    xb_plus: np.ndarray
    xb_minus: np.ndarray
    N: int = 4
    k_xE: float = 0.01
    k_T: float = 0.1
    delta: float = 0.3
    _scratch: np.ndarray = field(default_factory=lambda: np.empty(2), repr=False, compare=False)

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "x_E", _vec("regions.x_E", self.x_E, 2))
        set_(self, "a", _vec("regions.a", self.a, 2, positive=True))
        set_(self, "n_E", _even_int("regions.n_E", self.n_E, 2))
        set_(self, "N", _even_int("regions.N", self.N, 4))
        k = _number("regions.kappa", self.kappa, "0 < kappa < 1")
        if not 0.0 < k < 1.0:
            raise ConfigError("regions.kappa", self.kappa, "0 < kappa < 1")
        set_(self, "kappa", k)
        set_(self, "k_xE", _positive("gains.k_xE", self.k_xE))
        set_(self, "k_T", _positive("gains.k_T", self.k_T))
        d = _number("regions.delta", self.delta, "0 < delta <= 1")
        if not 0.0 < d <= 1.0:
            raise ConfigError("regions.delta", self.delta, "0 < delta <= 1")
        set_(self, "delta", d)
        set_(self, "xb_plus", _vec("regions.xb_plus", self.xb_plus, 2))
        set_(self, "xb_minus", _vec("regions.xb_minus", self.xb_minus, 2))
        if np.any(self.xb_minus >= self.xb_plus):
            raise ConfigError(
                "regions.xb_minus", self.xb_minus.tolist(), f"each component < xb_plus = {self.xb_plus.tolist()}"
            )

    # --- plain-Python views of the compiled functions (not for the hot path)
    def f_E(self, x) -> float:
        """Eq. (10)."""
        return superellipse(np.asarray(x, float), self.x_E, self.a, self.n_E, self._scratch)

    def f_Er(self, x) -> float:
        """Eq. (11)."""
        return superellipse(np.asarray(x, float), self.x_E, self.kappa * self.a, self.n_E, self._scratch)

    def f_T(self, x, x_d) -> float:
        """Eq. (13)."""
        return task_function(np.asarray(x, float), np.asarray(x_d, float), self.xb_plus, self.xb_minus)

    def P_E(self, x) -> tuple[float, np.ndarray]:
        """Eq. (12) and its gradient (17)."""
        g = np.empty(2)
        P = external_potential(np.asarray(x, float), self.x_E, self.a, self.n_E, self.kappa, self.k_xE, self.N, g)
        return P, g

    def P_T(self, x, x_d) -> tuple[float, np.ndarray]:
        """Eq. (14) and its gradient (18)."""
        g = np.empty(2)
        P = task_potential(np.asarray(x, float), np.asarray(x_d, float), self.xb_plus, self.xb_minus, self.k_T, self.N, g)
        return P, g

    def w(self, x) -> tuple[float, np.ndarray]:
        """The weight of (23) and c = ∂w/∂x."""
        g = np.empty(2)
        return weight(np.asarray(x, float), self.x_E, self.a, self.n_E, self.kappa, self.delta, g), g

    def task_ratios(self, x, x_d) -> np.ndarray:
        """S of (24): (x_b,c − x_c)/(x_b,c − x_d,c)."""
        S = np.empty(2)
        task_ratio(np.asarray(x, float), np.asarray(x_d, float), self.xb_plus, self.xb_minus, S)
        return S


POTENTIALS = ("paper", "bounded")


@dataclass(frozen=True)
class CartesianBox:
    """The Cartesian region (19) of the flange: a box of half-widths ``half`` about ``centre``.

    Args:
        centre: r_c (m, 3).
        half: |r_b − r_c| per coordinate (m, 3, > 0 where constrained).
        mask: which coordinates are constrained (3 bools); a planar SCARA leaves z free.
        N: order of the potential (even integer ≥ 4).
        potential: ``"paper"`` (eq. 20, grows like distance^{2N}) or ``"bounded"``
            (spec 8.4 b: the paper's near the box, gradient saturating far from it).
        saturation: for ``"bounded"``, the distance outside the box (m, > 0) at which
            the paper's term P_j reaches P_s, where the gradient starts to saturate.
    """

    centre: np.ndarray
    half: np.ndarray
    mask: np.ndarray = field(default_factory=lambda: np.array([1.0, 1.0, 0.0]))
    N: int = 4
    potential_kind: str = "paper"
    saturation: float = 0.05

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "centre", _vec("cartesian.centre", self.centre, 3))
        mask = np.asarray(self.mask, dtype=float).reshape(-1)
        if mask.size != 3 or not np.all(np.isin(mask, (0.0, 1.0))) or not mask.any():
            raise ConfigError("cartesian.constrain", self.mask, "3 booleans, at least one true")
        set_(self, "mask", mask)
        half = _vec("cartesian.half_width", self.half, 3)
        if np.any(half[mask > 0] <= 0):
            raise ConfigError("cartesian.half_width", self.half, "> 0 on every constrained coordinate")
        set_(self, "half", np.where(mask > 0, half, 1.0))
        set_(self, "N", _even_int("regions.N", self.N, 4))
        if self.potential_kind not in POTENTIALS:
            raise ConfigError("cartesian.potential", self.potential_kind, "one of " + ", ".join(map(repr, POTENTIALS)))
        set_(self, "saturation", _positive("cartesian.saturation_m", self.saturation))
        if self.potential_kind == "bounded":
            h = self.half
            fs = ((h + self.saturation) ** 2 - h ** 2) / h ** 2
            set_(self, "Ps", np.where(mask > 0, fs ** self.N / self.N, 0.0))
        else:
            set_(self, "Ps", np.zeros(3))

    def potential(self, r) -> tuple[float, np.ndarray]:
        """P_C/(k_p α_r) of (20) (or its bounded variant) and Δε_r of (21)."""
        g = np.empty(3)
        P = cartesian_potential(np.asarray(r, float), self.centre, self.half, self.mask, self.N, self.Ps, g)
        return P, g

    def saturated_gradient(self) -> np.ndarray:
        """lim |Δε_r,j| far from the box (m⁻¹) per coordinate: 2N P_s^{1−1/(2N)} / (h_j N^{1/(2N)}).

        Infinite for the paper's potential (its gradient grows like distance^{2N−1}).
        The bounded gradient overshoots this limit a little at a few saturation
        distances before settling (:meth:`max_gradient` gives its supremum).
        """
        N = self.N
        if self.potential_kind != "bounded":
            return np.where(self.mask > 0, np.inf, 0.0)
        return np.where(self.mask > 0, 2 * N * self.Ps ** (1 - 1 / (2 * N)) / (self.half * N ** (1 / (2 * N))), 0.0)

    def max_gradient(self, samples: int = 4000) -> np.ndarray:
        """sup over the distance of |Δε_r,j| per coordinate (m⁻¹), from a dense 1-D profile.

        Infinite for the paper's potential. For the bounded one it is the largest
        reference speed factor the pull can ask for, anywhere: the speed bound of an
        approach is α_r ‖J_r J_rᵀ‖ times this.
        """
        if self.potential_kind != "bounded":
            return np.where(self.mask > 0, np.inf, 0.0)
        out = np.zeros(3)
        g = np.empty(3)
        for j in range(3):
            if self.mask[j] == 0:
                continue
            d = self.half[j] * np.geomspace(1e-4, 1e4, samples)
            best = 0.0
            for dj in d:
                r = self.centre.copy()
                r[j] += self.half[j] + dj
                cartesian_potential(r, self.centre, self.half, self.mask, self.N, self.Ps, g)
                best = max(best, abs(g[j]))
            out[j] = best
        return out

    def contains(self, r) -> bool:
        """True when every constrained f_C,j < 0 (the flange is inside the box)."""
        r = np.asarray(r, float)
        inside = np.abs(r - self.centre) < self.half
        return bool(np.all(inside[self.mask > 0]))
