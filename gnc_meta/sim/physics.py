"""Batched physics: thrust model, equations of motion, RK4 (paper Eqs. EQOM1a-c).

All functions are pure and work on a batch (batch first): r, v are (N, 3),
m is (N,), thrust is (N, 3) in newtons.
"""

from __future__ import annotations

import torch


def clip_norm(thrust: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """Scale each row so that low <= |T| <= high, keeping its direction.

    A zero command has no direction; it is given straight up (+z) so that the
    engine still fires at T_min, as the norm clip implies thrust never falls
    below T_min. (N, 3) -> (N, 3)."""
    norm = thrust.norm(dim=-1, keepdim=True)
    up = torch.zeros_like(thrust)
    up[..., 2] = 1.0
    direction = torch.where(norm > 0, thrust / norm.clamp_min(1e-300), up)
    return direction * norm.clamp(low, high)


def mars_thrust(action: torch.Tensor, scale: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """Commanded thrust T = a * T_max, norm-clipped, then the engine-failure
    scale applied per axis and clipped again (REFERENCE, Mars environment).

    action (N, 3) dimensionless; scale (N, 3) (ones when no failure) -> (N, 3) [N]."""
    thrust = clip_norm(action * high, low, high)
    return clip_norm(thrust * scale, low, high)


def pulsed_thrust(action: torch.Tensor, thrust_n: float, threshold: float) -> torch.Tensor:
    """Asteroid pulsed thrusters: each axis fires -thrust_n, 0 or +thrust_n as the
    action component is below -threshold, within, or above +threshold (the clip to
    [-1, 1] the authors apply first does not change the bin). (N, 3) -> (N, 3) [N]."""
    return thrust_n * ((action > threshold).to(action.dtype) - (action < -threshold).to(action.dtype))


def asteroid_accel(r: torch.Tensor, v: torch.Tensor, target: torch.Tensor, gm: torch.Tensor,
                   omega: torch.Tensor, srp: torch.Tensor, attractive: bool = True) -> torch.Tensor:
    """Non-thrust acceleration of paper Eq. (EQOM2b) in the asteroid's rotating frame:
    a_SRP - GM r_a/|r_a|^3 + 2 v x w + (w x r_a) x w, r_a = r + target.

    r, v, omega, srp (N, 3); gm (N,) [m^3/s^2]; target (3,). -> (N, 3) [m/s^2]."""
    r_a = r + target
    dist = r_a.norm(dim=-1, keepdim=True)
    gravity = gm.unsqueeze(-1) * r_a / dist**3
    coriolis = 2.0 * torch.linalg.cross(v, omega)
    centrifugal = torch.linalg.cross(torch.linalg.cross(omega, r_a), omega)
    return srp + (-gravity if attractive else gravity) + coriolis + centrifugal


def mass_flow(thrust: torch.Tensor, isp_s: float, g_ref: float) -> torch.Tensor:
    """dm/dt = -|T| / (Isp g_ref), Eq. (EQOM1c). (N, 3) -> (N,)."""
    return -thrust.norm(dim=-1) / (isp_s * g_ref)


def rk4_step(r, v, m, thrust, mdot, accel_fn, dt: float, dry_mass: float):
    """One RK4 step of r' = v, v' = T/m + accel_fn(r, v), m' = mdot (thrust held).

    accel_fn(r, v) gives the non-thrust acceleration (N, 3). The mass is floored
    at the dry mass. Returns (r, v, m) after dt."""

    def deriv(ri, vi, mi):
        return vi, thrust / mi.unsqueeze(-1) + accel_fn(ri, vi)

    h = dt
    k1r, k1v = deriv(r, v, m)
    m_half = (m + 0.5 * h * mdot).clamp_min(dry_mass)
    k2r, k2v = deriv(r + 0.5 * h * k1r, v + 0.5 * h * k1v, m_half)
    k3r, k3v = deriv(r + 0.5 * h * k2r, v + 0.5 * h * k2v, m_half)
    m_end = (m + h * mdot).clamp_min(dry_mass)
    k4r, k4v = deriv(r + h * k3r, v + h * k3v, m_end)
    r_new = r + (h / 6.0) * (k1r + 2 * k2r + 2 * k3r + k4r)
    v_new = v + (h / 6.0) * (k1v + 2 * k2v + 2 * k3v + k4v)
    return r_new, v_new, m_end


def rk4_step_constant_accel(r, v, m, thrust, mdot, accel, dt: float, dry_mass: float):
    """`rk4_step` for a non-thrust acceleration `accel` (N, 3) that is constant
    over the step (Mars: gravity + a_env). The RK4 stages are then known in
    closed form, so the same RK4 update costs a handful of tensor operations:

        v+ = v + h c + T h/6 (1/m1 + 4/m2 + 1/m4)
        r+ = r + h v + h^2/2 c + T h^2/6 (1/m1 + 2/m2)

    with m1, m2, m4 the masses at the start, middle and end of the step."""
    h = dt
    inv1 = 1.0 / m
    inv2 = 1.0 / (m + 0.5 * h * mdot).clamp_min(dry_mass)
    m_end = (m + h * mdot).clamp_min(dry_mass)
    inv4 = 1.0 / m_end
    w_v = ((h / 6.0) * (inv1 + 4.0 * inv2 + inv4)).unsqueeze(-1)
    w_r = ((h * h / 6.0) * (inv1 + 2.0 * inv2)).unsqueeze(-1)
    v_new = v + h * accel + w_v * thrust
    r_new = r + h * v + (0.5 * h * h) * accel + w_r * thrust
    return r_new, v_new, m_end


def velocity_glideslope_deg(v: torch.Tensor) -> torch.Tensor:
    """Glideslope as the elevation angle of the velocity, atan(|v_z| / |v_xy|) in
    degrees (90 = straight down). (N, 3) -> (N,)."""
    return torch.rad2deg(torch.atan2(v[..., 2].abs(), v[..., :2].norm(dim=-1)))


# gs of the authors' path angle when no earlier position is far enough above (REFERENCE).
PATH_GLIDESLOPE_NONE = 100.0


def path_reference(path: torch.Tensor, count: torch.Tensor, r: torch.Tensor,
                   ref_height_m: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference of the authors' path glideslope: the latest earlier navigation-step
    position whose altitude differs from z by more than `ref_height_m`.

    path (N, K, 3) navigation-step positions, oldest first, of which the first count (N,) are
    valid; r (N, 3) the current position. -> (r_ref (N, 3), found (N,) bool); r_ref is
    path[:, 0] where none was found."""
    k = torch.arange(path.shape[1], device=path.device)
    far = ((path[..., 2] - r[:, None, 2]).abs() > ref_height_m) & (k < count[:, None])
    last = torch.where(far, k, -1).amax(dim=1)  # -1: none
    ref = path[torch.arange(path.shape[0], device=path.device), last.clamp_min(0)]
    return ref, last >= 0


def path_ratio(ref: torch.Tensor, found: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """gs = |z_ref - z| / |xy_ref - xy| (PATH_GLIDESLOPE_NONE where no reference was found;
    inf for a purely vertical path). ref, r (N, 3); found (N,) bool. -> (N,)."""
    gs = (ref[:, 2] - r[:, 2]).abs() / (ref[:, :2] - r[:, :2]).norm(dim=-1)
    return torch.where(found, gs, torch.full_like(gs, PATH_GLIDESLOPE_NONE))


def path_glideslope_deg(path: torch.Tensor, count: torch.Tensor, r: torch.Tensor,
                        ref_height_m: float) -> torch.Tensor:
    """Glideslope as the authors measure it (REFERENCE, 'Mars environment'): the
    elevation angle of the path from r_ref to r, where r_ref is the latest earlier
    navigation-step position whose altitude differs from z by more than
    `ref_height_m` (`path_reference`); gs = |z_ref - z| / |xy_ref - xy|
    (PATH_GLIDESLOPE_NONE when there is no such position), returned as atan(gs) in degrees.

    path (N, K, 3) navigation-step positions, of which the first count (N,) are
    valid; r (N, 3) the current position. -> (N,)."""
    return torch.rad2deg(torch.atan(path_ratio(*path_reference(path, count, r, ref_height_m), r)))
