"""DR/DV energy-optimal closed-loop guidance (Battin p. 558; D'Souza 1997).

t_go is the smallest positive real root of

    (|g|^2 / 2) t^4 - 2 (v.v) t^2 - 12 (v.r) t - 18 (r.r) = 0,

solved for the whole batch at once as the eigenvalues of the (N, 4, 4)
companion matrices. The commanded acceleration is

    a_c = -6 r / t_go^2 - 4 v / t_go - g,

and the thrust m0 a_c is returned as an action (thrust / T_max), so the
simulator clips it exactly as it clips a learned policy's action.
"""

from __future__ import annotations

import torch

from gnc_meta.guidance.base import Controller
from gnc_meta.guidance.drdv_config import DrdvConfig
from gnc_meta.sim.lander import Observation

_EPS = 1e-12


def smallest_positive_root(coeffs: torch.Tensor, imag_tol: float = 1e-7) -> tuple[torch.Tensor, torch.Tensor]:
    """Smallest positive real root of each quartic c4 t^4 + c3 t^3 + c2 t^2 + c1 t + c0.

    coeffs (N, 5) ordered c4..c0 with c4 != 0. Returns (roots (N,), found (N,) bool);
    roots are NaN where no positive real root exists."""
    monic = coeffs[:, 1:] / coeffs[:, :1]  # (N, 4): c3..c0 over c4
    n = coeffs.shape[0]
    companion = torch.zeros(n, 4, 4, dtype=coeffs.dtype, device=coeffs.device)
    companion[:, 0, :] = -monic
    companion[:, 1, 0] = 1.0
    companion[:, 2, 1] = 1.0
    companion[:, 3, 2] = 1.0
    eig = torch.linalg.eigvals(companion)  # (N, 4) complex
    real = eig.real
    is_real = eig.imag.abs() <= imag_tol * real.abs().clamp_min(1.0)
    candidate = torch.where(is_real & (real > 0), real, torch.full_like(real, float("inf")))
    roots = candidate.amin(dim=-1)
    found = torch.isfinite(roots)
    return torch.where(found, roots, torch.full_like(roots, float("nan"))), found


def depressed_quartic_roots(p: torch.Tensor, q: torch.Tensor, s: torch.Tensor):
    """Real roots of t^4 + p t^2 + q t + s = 0 by Ferrari's method, batched.

    Returns (roots (4, N), real (4, N) bool mask per root): root-major, so that the
    batch is the contiguous dimension of every later operation on them. The resolvent cubic
    m^3 + p m^2 + (p^2/4 - s) m - q^2/8 = 0 always has a positive root for
    q != 0; we take its largest real root by Cardano / the trigonometric form."""
    q = torch.where(q.abs() < 1e-12, torch.full_like(q, 1e-12), q)  # Ferrari needs m != 0
    a2, a1, a0 = p, p * p / 4 - s, -q * q / 8
    pc = a1 - a2 * a2 / 3
    qc = 2 * a2**3 / 27 - a2 * a1 / 3 + a0
    disc = (qc / 2) ** 2 + (pc / 3) ** 3
    sq = disc.clamp_min(0).sqrt()
    one_real = torch.copysign((-qc / 2 + sq).abs() ** (1 / 3), -qc / 2 + sq) + \
        torch.copysign((-qc / 2 - sq).abs() ** (1 / 3), -qc / 2 - sq)
    rad = (-pc / 3).clamp_min(1e-300).sqrt()
    cos_arg = (qc / 2 / (-(rad**3))).clamp(-1, 1)
    three_real = 2 * rad * torch.cos(torch.acos(cos_arg) / 3)
    m = torch.where(disc > 0, one_real, three_real) - a2 / 3
    m = m.clamp_min(1e-300)
    root2m = (2 * m).sqrt()
    roots, real = [], []
    for sign in (1.0, -1.0):
        d = -(2 * p + 2 * m + sign * 2 * q / root2m)
        sd = d.clamp_min(0).sqrt()
        for pm in (1.0, -1.0):
            roots.append((sign * root2m + pm * sd) / 2)
            real.append(d >= 0)
    return torch.stack(roots), torch.stack(real)


def row_dot(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Row-wise dot product of (N, 3) tensors: the same sum, term by term, as
    (x * y).sum(-1), which torch reduces several times slower over a last dimension of 3."""
    xy = x * y
    return xy[:, 0] + xy[:, 1] + xy[:, 2]


def time_to_go(r: torch.Tensor, v: torch.Tensor, g: torch.Tensor, t_go_min: float) -> torch.Tensor:
    """DR/DV t_go (N,) for r, v (N, 3) and gravity g (3,).

    The smallest positive real root of the quartic, from Ferrari's closed form
    polished by Newton steps and checked (rows where
    it fails fall back to the companion-matrix eigenvalues). Where the quartic has no positive real root
    (zero gravity, or r = 0) the closing-time estimate |r| / |v| is used
    instead, so t_go is always defined."""
    g2 = float(g.dot(g))
    fallback = r.norm(dim=-1) / v.norm(dim=-1).clamp_min(_EPS)
    if g2 <= 0:
        return fallback.clamp_min(t_go_min)
    a = 0.5 * g2
    b, c, d = -2.0 * row_dot(v, v), -12.0 * row_dot(v, r), -18.0 * row_dot(r, r)
    roots, real = depressed_quartic_roots(b / a, c / a, d / a)  # (4, N): b, c, d broadcast
    for _ in range(4):  # Newton polish of every candidate
        f = ((a * roots * roots + b) * roots + c) * roots + d
        df = (4 * a * roots * roots + 2 * b) * roots + c
        roots = torch.where(df.abs() > 1e-12, roots - f / df, roots)
    # Ferrari loses precision on nearly-cancelling pairs: keep a candidate only
    # if the polished value is a root to within rounding of the terms' sizes.
    t2 = roots * roots
    f = ((a * t2 + b) * roots + c) * roots + d
    scale = a * t2 * t2 + b.abs() * t2 + c.abs() * roots.abs() + d.abs()
    valid = real & (roots > 0) & (f.abs() <= 1e-7 * scale)
    candidate = torch.where(valid, roots, torch.full_like(roots, float("inf")))
    best = candidate.amin(dim=0)
    # d < 0 < a guarantees a positive root; where Ferrari lost it, ask the
    # (slower, exact) companion-matrix eigenvalues for just those rows.
    lost = ~torch.isfinite(best) & (d < 0)
    if bool(lost.any()):
        coeffs = torch.stack([torch.full_like(d[lost], a), torch.zeros_like(d[lost]), b[lost], c[lost], d[lost]],
                             dim=-1)
        best = best.clone()
        best[lost] = smallest_positive_root(coeffs)[0]
    t_go = torch.where(torch.isfinite(best), best, fallback)
    return t_go.clamp_min(t_go_min)


class DrdvController(Controller):
    """DR/DV behind the common controller interface (memoryless)."""

    name = "drdv"

    def __init__(self, config: DrdvConfig):
        self.config = config
        self.g = torch.tensor(config.gravity_mps2, dtype=torch.float64)

    def acceleration(self, r: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Commanded acceleration a_c (N, 3)."""
        cfg = self.config
        g = self.g.to(dtype=r.dtype, device=r.device)
        t_go = time_to_go(r, v, g, cfg.t_go_min_s).unsqueeze(-1)
        a_c = -6.0 * r / t_go**2 - 4.0 * v / t_go
        return a_c - g if cfg.gravity_in_command else a_c

    def act(self, obs: Observation, state):
        cfg = self.config
        r, v = obs.position.double(), obs.velocity.double()
        mass = obs.initial_mass.double() if cfg.use_true_mass else torch.full_like(obs.initial_mass.double(), cfg.nominal_mass_kg)
        thrust = mass.unsqueeze(-1) * self.acceleration(r, v)
        return thrust / cfg.thrust_max_n, state
