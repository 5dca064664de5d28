"""The hinge's branches and the exact implicit solve of one step.

Eq. 3 is piecewise linear in φ with a Coulomb term: on every branch
(stiffness region j ∈ {0: φ < s1, 1: in the gap, 2: φ > s2} and friction
state slip+, slip−, stick) the hinge moment is affine, so the implicit
Newmark equation for the one scalar hinge moment has a closed-form
solution per branch; the step takes the branch whose solution is
consistent (Newton on a piecewise-linear scalar equation converges in one
iteration once its branch is right). sign(φ̇) is set-valued at φ̇ = 0
(stick, |friction| ≤ Fc), never smoothed.
"""

from __future__ import annotations

from ..hinge import HingeParams

SLIP_POS, SLIP_NEG, STICK = 1, -1, 0


def region(p: HingeParams, phi: float) -> int:
    return 0 if phi < p.s1 else (2 if phi > p.s2 else 1)


def slopes(p: HingeParams):
    """Affine pieces of F_nonlinear: F = k_j φ + d_j on region j."""
    k = (p.K1, p.K2, p.K3)
    d = (-p.K1 * p.s1, -p.K2 * p.s1, p.K2 * (p.s2 - p.s1) - p.K3 * p.s2)
    return k, d


def solve_step(p: HingeParams, k_ref: float, p_phi, p_dphi, w_phi, w_dphi, hint=None, only=None):
    """Hinge residual ρ = f_h − k_ref φ − C1 φ̇ at the end of a step whose
    end state is x = x_pred + w ρ (φ = p_phi + w_phi ρ, φ̇ = p_dphi + w_dphi ρ).

    Returns (ρ, region, friction state). The branch ``hint`` (the previous
    step's) is tried first.
    """
    ks, ds = slopes(p)
    if only is not None:                   # a sub-step up to an event keeps its branch
        j, s = only
        kj, dj = ks[j] - k_ref, ds[j]
        if s == STICK and p.Fc > 0:
            return -p_dphi / w_dphi, j, s
        return (p.P + p.Fc * s + kj * p_phi + dj) / (1.0 - kj * w_phi), j, s
    order = [hint] if hint is not None else []
    order += [(j, s) for j in (1, 0, 2) for s in (SLIP_POS, SLIP_NEG, STICK) if (j, s) != hint]
    best: tuple[float, float, int, int] | None = None
    for j, s in order:
        kj, dj = ks[j] - k_ref, ds[j]
        if s == STICK:
            if p.Fc <= 0:
                continue
            rho = -p_dphi / w_dphi
            phi = p_phi + w_phi * rho
            fric = rho - (p.P + kj * phi + dj)
            ok = abs(fric) <= p.Fc * (1 + 1e-12)
            bad = max(abs(fric) - p.Fc, 0.0)
        else:
            rho = (p.P + p.Fc * s + kj * p_phi + dj) / (1.0 - kj * w_phi)
            phi = p_phi + w_phi * rho
            dphi = p_dphi + w_dphi * rho
            ok = (s * dphi >= 0) or (p.Fc <= 0)
            bad = max(-s * dphi, 0.0) * abs(p.Fc)
        jr = region(p, phi)
        ok = ok and jr == j
        if ok:
            if p.Fc <= 0:               # no friction: the sign state is only bookkeeping
                s = SLIP_POS if (p_dphi + w_dphi * rho) >= 0 else SLIP_NEG
            return rho, j, s
        # keep the least inconsistent one in case of a roundoff tie at a corner
        score = bad + (0 if jr == j else abs(phi - (p.s1 if j != 2 and jr != 2 else p.s2)) * 1e6)
        if best is None or score < best[0]:
            best = (score, rho, j, s)
    assert best is not None  # order holds all nine (region, state) pairs
    return best[1], best[2], best[3]
