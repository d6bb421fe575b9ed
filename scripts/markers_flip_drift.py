"""Why the stacked law's kernel (rfc/law_m.py) and its numpy reference (rfc.markers step_markers_reference) part by
~3e-6 relative when the image of three markers passes through collinear, with the projection on (docs/quirks.md,
"The stacked law's kernels").

    python scripts/markers_flip_drift.py [--delta 0.2]

The run of tests/test_markers_mirror.py's flip (the example's controller, all three markers measured, marker 3's image
moved across the line of markers 1 and 2 in 400 steps, collinear between steps 199 and 200), once on the kernel and
once on the reference, prints: where they part, which projection moved there, the conditioning of the stacked
nominal Ĵ₀ (its Ĵ₀⁺ = Ĵ₀ᵀ (Ĵ₀ Ĵ₀ᵀ)⁻¹ is the stacked set's), the eigen gap of sym(Ĵ Ĵ₀⁺) there, and the drift of the
reference alone when Ĵ₀ Ĵ₀ᵀ is changed by one ulp (relative 2.2e-16, seeded) before its inverse. Reads no file but
the example config; writes nothing.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"


def flip_steps(delta: float, reference: bool, steps: int = 400, stacked_margin: float | None = None) -> np.ndarray:
    """(τ, the controller's records) per step through the flip (tests/test_markers_mirror.py::_flip_steps with the
    projection on; ``stacked_margin``: the stacked set's ε_s instead of the projection's own, 0 off)."""
    from rfc.config import load
    from rfc.setup import build

    cfg = load(EXAMPLE)
    cfg["adaptation"]["mirror_guard"] = delta
    s = build(cfg)
    c = s.controller
    c.reference = reference
    if stacked_margin is not None:
        c.projection.stacked_margin = float(stacked_margin)
    c.reset()
    assert c.uses_kernel() is (not reference)
    c._v["confidence"][0] = c.T_c + c.T_w  # w = 1
    c._v["clock"][0] = 1.0
    xd = np.asarray(s.trajectory.centre, float).reshape(-1)
    q, qd = np.asarray(s.q0, float).copy(), 0.05 * np.cos(np.arange(c.n))
    base = xd + np.array([0.4, -0.3, 0.2, 0.1, -0.3, 0.2])
    p1, p2, p3 = base[0:2], base[2:4], base[4:6]
    d = p2 - p1
    foot = p1 + np.dot(p3 - p1, d) / np.dot(d, d) * d
    seen = np.ones(3, np.int64)
    rows = []
    for k in range(steps):
        x = base.copy()
        x[4:6] = p3 + 2.0 * (k / (steps - 1)) * (foot - p3)
        meas = np.concatenate([x, np.zeros(6)])
        meas[10:12] = 2.0 * (foot - p3) / ((steps - 1) * c.dt)
        tau = c.step_markers(k * c.dt, q, qd, meas, seen).copy()
        rows.append(np.concatenate([tau, c.records]))
    return np.array(rows)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per step: max over the columns of |a − b| / (the column's largest |b|), NaNs skipped."""
    ok = ~np.isnan(a) & ~np.isnan(b)
    scale = np.where(ok, np.abs(b), 0.0).max(axis=0)
    scale[scale == 0] = 1.0
    return np.where(ok, np.abs(a - b) / scale, 0.0).max(axis=1)


def main(argv=None) -> int:
    import rfc.adaptation as ad
    import rfc.markers as mk

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delta", type=float, default=0.2, help="adaptation.mirror_guard (0: off)")
    args = ap.parse_args(argv)
    kern = flip_steps(args.delta, reference=False)
    # the reference, watched: the stacked set's conditioning and moves, the per-feature sets' moves (the class's
    # methods are wrapped only now: uses_kernel would send a wrapped run to the reference)
    info: dict[int, dict] = {}
    step = [0]
    stacked0, pj0, sm0 = mk.MarkerProjection.stacked, ad._project_jacobian, mk.MarkerController.step_markers

    def stacked(self, theta_k, kin, x, Gam):
        A = np.concatenate([kin.jacobian_basis_rows(x, Gam, a) for a in range(kin.m)], axis=1)
        J0 = np.tensordot(self.theta_k0, A, axes=1)
        B = np.einsum("irc,cs->irs", A, J0.T @ np.linalg.inv(J0 @ J0.T))
        lam = np.linalg.eigvalsh(np.tensordot(theta_k, 0.5 * (B + np.transpose(B, (0, 2, 1))), axes=1))
        moved = stacked0(self, theta_k, kin, x, Gam)
        info.setdefault(step[0], {}).update(cond=np.linalg.cond(J0 @ J0.T), lam=lam[0], gap=lam[1] - lam[0],
                                            stacked=moved)
        return moved

    def pj(theta, *a):
        moved = pj0(theta, *a)
        info.setdefault(step[0], {})["feature"] = info.get(step[0], {}).get("feature", False) or moved
        return moved

    def step_markers(self, t, *a):
        step[0] = int(round(t / self.dt))
        return sm0(self, t, *a)

    mk.MarkerProjection.stacked, ad._project_jacobian, mk.MarkerController.step_markers = stacked, pj, step_markers
    try:
        ref = flip_steps(args.delta, reference=True)
    finally:
        mk.MarkerProjection.stacked, ad._project_jacobian, mk.MarkerController.step_markers = stacked0, pj0, sm0
    rel = relative(kern, ref)
    k1 = int(np.argmax(rel > 1e-10))
    moves = [k for k, v in sorted(info.items()) if v.get("stacked")]
    print(f"mirror_guard = {args.delta}: kernel vs reference, max relative difference {rel.max():.3g} "
          f"(step {int(rel.argmax())}); up to step {k1 - 1}: {rel[:k1].max():.3g}; first above 1e-10: step {k1}")
    print(f"the stacked projection moved θ̂_k at steps {moves}; a per-feature one at "
          f"{[k for k, v in sorted(info.items()) if v.get('feature')]}")
    for k in range(k1 - 2, k1 + 4):
        v = info[k]
        print(f"  step {k}: relative {rel[k]:.3g}, cond(Ĵ₀Ĵ₀ᵀ) {v['cond']:.3g}, λ_min(sym ĴĴ₀⁺) {v['lam']:.3g}, "
              f"gap to λ_2 {v['gap']:.3g}, stacked moved {v['stacked']}")
    print(f"  cond(Ĵ₀Ĵ₀ᵀ) at step 0: {info[0]['cond']:.3g}, at step 300: {info[300]['cond']:.3g}")
    rng = np.random.default_rng(0)
    inv0 = np.linalg.inv

    def inv_ulp(M):
        if M.shape == (6, 6):
            E = M * (1.0 + 2.2e-16 * rng.standard_normal(M.shape))
            return inv0(0.5 * (E + E.T))
        return inv0(M)

    np.linalg.inv = inv_ulp
    try:
        pert = flip_steps(args.delta, reference=True)
    finally:
        np.linalg.inv = inv0
    off = relative(flip_steps(args.delta, reference=False, stacked_margin=0.0),
                   flip_steps(args.delta, reference=True, stacked_margin=0.0))
    print(f"with the stacked set off (ε_s = 0; the per-feature sets on): kernel vs reference max relative {off.max():.3g}")
    print(f"the reference against itself with Ĵ₀Ĵ₀ᵀ changed by one ulp before its inverse: max relative "
          f"{relative(pert, ref).max():.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
