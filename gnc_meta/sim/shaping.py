"""Target velocity field of the shaping reward, paper Eqs. (vtarg1a-e).

Above `aim_altitude_m` the lander is guided towards a point 15 m above the
target while aiming for v_z = -2 m/s; below it the field is purely vertical.
"""

from __future__ import annotations

import torch

from gnc_meta.sim.spec import ShapingField

_EPS = 1e-9


def target_velocity(r: torch.Tensor, v: torch.Tensor, v0: torch.Tensor, field: ShapingField):
    """v_targ (N, 3) and t_go (N,) for positions r (N, 3), velocities v (N, 3)
    and field speeds v0 (N,)."""
    z = r[..., 2:3]
    if field.piecewise:
        aim = r.new_tensor([0.0, 0.0, field.aim_altitude_m])
        high = z > field.aim_altitude_m  # (N, 1)
        r_low = torch.cat([torch.zeros_like(r[..., :2]), z], dim=-1)
        r_hat = torch.where(high, r - aim, r_low)
        v_aim = torch.where(high, r.new_tensor(field.v_aim_high_mps), r.new_tensor(field.v_aim_low_mps))
        v_hat = v - torch.cat([torch.zeros_like(v[..., :2]), v_aim], dim=-1)
        tau = torch.where(high, r.new_tensor(field.tau1_s), r.new_tensor(field.tau2_s)).squeeze(-1)
    else:
        r_hat, v_hat = r, v
        tau = r.new_tensor(field.tau1_s)
    r_norm = r_hat.norm(dim=-1)
    t_go = r_norm / v_hat.norm(dim=-1).clamp_min(_EPS)
    unit = r_hat / r_norm.clamp_min(_EPS).unsqueeze(-1)
    v_targ = -v0.unsqueeze(-1) * unit * (1.0 - torch.exp(-t_go / tau)).unsqueeze(-1)
    return v_targ, t_go
