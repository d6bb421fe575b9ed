"""The null-space posture term for 2m < n (issue #18, item 4): q̂˙_r += N^⊕ ψ(q), ψ = −k_null ∇H(q).

The stacked law (rfc.markers) servoes 2m image coordinates; on an arm with n > 2m joints the remaining
n − 2m directions (and, while the Cartesian box acts, those J_r leaves free) are the arm's self-motion. This
module gives a term added to the reference velocity q̂˙_r that moves the arm along them, away from its joint
limits, without entering the proof's balance (docs/theory.md, "Redundancy: a null-space posture term").

**The cost H** (the known arm's URDF limits only, nominal knowledge): for each joint i with finite limits
[lo_i, hi_i] and range R_i = hi_i − lo_i, and the margin μ (``controller.null_space_margin``, a fraction of
the range in (0, 0.5]), the push starts μ R_i inside each limit:

    ρ_i = (q_i − (hi_i − μ R_i)) / (μ R_i)   above hi_i − μ R_i,
    ρ_i = (q_i − (lo_i + μ R_i)) / (μ R_i)   below lo_i + μ R_i,   ρ_i = 0 between,
    H = Σ_i ½ μ R_i ρ_i²  (rad),   ∂H/∂q_i = ρ_i,   ψ = −k_null ∇H  (k_null in rad/s: ψ_i = −k_null at a limit).

μ = 0.5 is the classic centring cost (ρ_i = (q_i − mid_i)/(R_i/2) everywhere). H is C¹ and ψ continuous.

**The projector N^⊕.** The proof (V̇ = −D) meets q̂˙_r only through k_p uᵀ q̂˙_r, u = α_x ĴᵀẐ⁻¹Δε_x + ᾱ_r J_rᵀΔε_r
(rfc.markers); so the added term must satisfy uᵀ N^⊕ ψ = 0, i.e. N^⊕ must annihilate every row that can carry a
non-zero part of u: marker a's rows Ĵ_a wherever Δε_x,a ≠ 0 (inside the external region, f_E(x_a) < 0), and J_r
wherever ᾱ_r Δε_r ≠ 0 (the fade not complete and the flange outside its box on a constrained axis). A plain
projector onto the null space of those rows jumps when a row enters; this one blends, as the feed-forward does
(Mansard, Remazeilles & Chaumette 2009), with an activation h per row block that is 1 wherever the block can
carry u and falls to 0 only where it cannot:

    N^⊕ = Σ_{P ⊆ {h > 0}} (Π_{b∈P} h_b Π_{b∉P} (1 − h_b)) N_P,   N_P = I − A_P⁺ A_P (A_P: the rows of the blocks in P),
    h_a = 1 − σ(f_E(x_a)/δ_N)                for a measured marker (0 for one not measured),
    h_r = h_c(c) · h_box(r),  h_c = 1 for c ≤ T_c, 1 − σ((c − T_c)/T_w) after (1 when fade_s = 0),
    h_box = 1 − Π_j (1 − σ((f_C,j + β)/β)) over the constrained axes (1 on and outside the box, 0 deep inside),

σ the spec's smoothstep, δ_N = ``controller.null_space_band`` (of f_E: the band outside the external region over
which a measured marker's rows fade out) and β = :data:`BOX_BAND`. Every set P of weight > 0 holds every block
with h = 1, so N_P u = 0 for each, N^⊕ u = 0 and (N^⊕ symmetric) uᵀ N^⊕ ψ = 0 exactly (to round-off: the ranks
of A_P are taken at :data:`RANK_TOL` of σ_max). N^⊕ is continuous in (q, x, c) as markers enter and leave and as
the fade moves. With k_null = 0 nothing is computed and q̂˙_r is untouched (bit for bit).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .layout import Layout, fixed_accessors, follow_sources
from .regions import smoothstep5

#: β of h_box: the band (of f_C,j = (r_j − c_j)²/h_j² − 1) inside the box over which J_r's rows fade out
BOX_BAND = 0.5
#: the relative singular-value threshold of A_P's rank in N_P = I − A_P⁺A_P
RANK_TOL = 1e-12

#: the constants of :func:`add_null_space` (``prm``, packed once by :func:`null_space_params`)
NULL_SPACE_PRM = Layout("null-space prm", [
    ("k_null", 1, False, "rad/s", "k_null of ψ = −k_null ∇H (0: no term)"),
    ("margin", 1, False, "1", "μ, the fraction of each joint's range where the push starts"),
    ("band", 1, False, "1", "δ_N, the band of f_E over which a measured marker's rows fade out"),
    ("T_c", 1, False, "s", "the fade's T_c (cartesian.fade_s)"),
    ("T_w", 1, False, "s", "the width of h_c's fall after T_c"),
    ("x_E", 2, False, "image", "the external region's centre"),
    ("a", 2, False, "image", "the external region's half-axes"),
    ("n_E", 1, False, "-", "the external region's (even) exponent"),
    ("box_centre", 3, False, "m", "the Cartesian box's centre"),
    ("box_half", 3, False, "m", "the box's half-widths"),
    ("box_mask", 3, False, "-", "1 on a constrained axis"),
    ("beta", 1, False, "1", "β of h_box (BOX_BAND)"),
])
nget, _nput, nview = fixed_accessors(NULL_SPACE_PRM, "n")
N_PRM = NULL_SPACE_PRM.end


def null_space_params(k_null, margin, band, T_c, T_w, regions, box) -> np.ndarray:
    """The constants of :func:`add_null_space` as one float array (the layout :data:`NULL_SPACE_PRM`)."""
    p = np.zeros(N_PRM)
    NULL_SPACE_PRM.pack(p, {"k_null": k_null, "margin": margin, "band": band, "T_c": T_c, "T_w": T_w,
                            "x_E": regions.x_E, "a": regions.a, "n_E": regions.n_E, "box_centre": box.centre,
                            "box_half": box.half, "box_mask": box.mask, "beta": BOX_BAND})
    return p


@njit(cache=True)
def joint_limit_gradient(q, qi, lo, hi, margin, grad) -> float:
    """H(q) of the module docstring; writes ∇H (nv,) into ``grad``. ``qi`` (nv,) the index into q of each joint's
    angle, ``lo``, ``hi`` (nv,) its limits (±inf or lo >= hi: no cost for that joint)."""
    H = 0.0
    for i in range(grad.shape[0]):
        grad[i] = 0.0
        if not (np.isfinite(lo[i]) and np.isfinite(hi[i]) and hi[i] > lo[i]):
            continue
        w = margin * (hi[i] - lo[i])
        qq = q[qi[i]]
        if qq > hi[i] - w:
            rho = (qq - (hi[i] - w)) / w
        elif qq < lo[i] + w:
            rho = (qq - (lo[i] + w)) / w
        else:
            continue
        grad[i] = rho
        H += 0.5 * w * rho * rho
    return H


@njit(cache=True)
def marker_activation(x0, x1, prm) -> float:
    """h_a of a measured marker at (x0, x1): 1 inside the external region, 0 beyond the band δ_N of f_E."""
    ne = nget(prm, "n_E")
    xE, a = nview(prm, "x_E"), nview(prm, "a")
    d0 = abs(x0 - xE[0]) / a[0]  # n_E even (P5)
    d1 = abs(x1 - xE[1]) / a[1]
    fE = d0 ** ne + d1 ** ne - 1.0
    if fE <= 0.0:
        return 1.0
    s, _ = smoothstep5(fE / nget(prm, "band"))
    return 1.0 - s


@njit(cache=True)
def cartesian_activation(r, conf, prm) -> float:
    """h_r = h_c(c) h_box(r) (module docstring): 1 wherever ᾱ_r Δε_r can be non-zero."""
    Tc = nget(prm, "T_c")
    hc = 1.0
    if Tc > 0.0 and conf > Tc:
        s, _ = smoothstep5((conf - Tc) / nget(prm, "T_w"))
        hc = 1.0 - s
    if hc == 0.0:
        return 0.0
    beta = nget(prm, "beta")
    bc, bh, bm = nview(prm, "box_centre"), nview(prm, "box_half"), nview(prm, "box_mask")
    off = 1.0
    for j in range(3):
        if bm[j] != 0.0:
            f = (r[j] - bc[j]) ** 2 / bh[j] ** 2 - 1.0
            s, _ = smoothstep5((f + beta) / beta)
            off *= 1.0 - s
    return hc * (1.0 - off)


@njit(cache=True)
def null_projector(A, N) -> None:
    """N (n × n) = I − A⁺A, the orthogonal projector onto the null space of A (k × n; k = 0: I)."""
    n = N.shape[0]
    for i in range(n):
        for j in range(n):
            N[i, j] = 1.0 if i == j else 0.0
    if A.shape[0] == 0:
        return
    _, s, vh = np.linalg.svd(A)
    if s[0] <= 0.0:
        return
    for k in range(s.shape[0]):
        if s[k] > RANK_TOL * s[0]:
            for i in range(n):
                for j in range(n):
                    N[i, j] -= vh[k, i] * vh[k, j]


@njit(cache=True)
def blended_projector(J, h, Jr, hr, N) -> None:
    """N^⊕ (module docstring) into N (n × n): J (2m × n) the stacked Ĵ, h (m,) each marker's activation, Jr (3 × n)
    and its activation hr. Blocks with h = 1 are in every set; at most 2^k sets for the k blocks with 0 < h < 1."""
    m = h.shape[0]
    n = N.shape[0]
    hb = np.empty(m + 1)
    hb[:m] = h
    hb[m] = hr
    full = np.zeros(m + 1, np.bool_)
    npart = 0
    part = np.empty(m + 1, np.int64)
    for b in range(m + 1):
        if hb[b] >= 1.0:
            full[b] = True
        elif hb[b] > 0.0:
            part[npart] = b
            npart += 1
    for i in range(n):
        for j in range(n):
            N[i, j] = 0.0
    NP = np.empty((n, n))
    inP = np.empty(m + 1, np.bool_)
    for bits in range(1 << npart):
        wP = 1.0
        for b in range(m + 1):
            inP[b] = full[b]
        for k in range(npart):
            b = part[k]
            if (bits >> k) & 1:
                inP[b] = True
                wP *= hb[b]
            else:
                wP *= 1.0 - hb[b]
        if not wP > 0.0:
            continue
        rows = 0
        for b in range(m):
            if inP[b]:
                rows += 2
        if inP[m]:
            rows += 3
        A = np.empty((rows, n))
        k = 0
        for b in range(m):
            if inP[b]:
                A[k] = J[2 * b]
                A[k + 1] = J[2 * b + 1]
                k += 2
        if inP[m]:
            A[k:k + 3] = Jr
        null_projector(A, NP)
        for i in range(n):
            for j in range(n):
                N[i, j] += wP * NP[i, j]


@njit(cache=True)
def add_null_space(qr, q, J, x, seen, Jr, r, conf, qi, lo, hi, prm) -> float:
    """q̂˙_r += N^⊕ ψ(q) in place (module docstring); returns H(q). Plain arrays: qr (n,), q (nq,), J (2m × n) the
    stacked Ĵ (rows of a marker not measured are not read), x (2m,) the measured images, seen (m,) 1/True for a
    measured marker, Jr (3 × n), r (3,) the flange, conf the confidence c, qi/lo/hi (n,) the joints' angle index and
    URDF limits, prm the constants of :func:`null_space_params`. k_null = 0: returns 0 and leaves qr untouched."""
    k = nget(prm, "k_null")
    if k == 0.0:
        return 0.0
    n = qr.shape[0]
    m = seen.shape[0]
    grad = np.empty(n)
    H = joint_limit_gradient(q, qi, lo, hi, nget(prm, "margin"), grad)
    if H == 0.0:
        return 0.0
    h = np.zeros(m)
    for a in range(m):
        if seen[a]:
            h[a] = marker_activation(x[2 * a], x[2 * a + 1], prm)
    hr = cartesian_activation(r, conf, prm)
    N = np.empty((n, n))
    blended_projector(J, h, Jr, hr, N)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += N[i, j] * grad[j]
        qr[i] -= k * acc
    return H


from . import layout as _layout, regions as _regions  # noqa: E402

CACHE_FLUSHED = follow_sources((marker_activation, cartesian_activation, add_null_space), _layout, _regions)
