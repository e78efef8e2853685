"""JTPWM-DRL: torchrl's SACLoss with a critic target that mixes in the world model's return Q_w.

The paper's eq. 16: ``Q_w(s, a) = sum_m mu(T_m) G(T_m)`` over the M interaction scenarios JTPWM predicts.
Here, for every sampled transition:

1. the bus's part of the scenario comes from the action being evaluated: ``a`` held over the horizon in
   the bus's kinematic model (throttle and brake through its drive and brake forces, steering through
   the bicycle model), in the bus frame at t;
2. the others react to that plan: the plan-conditioned world model predicts M joint futures of the
   agents around the bus with probabilities mu_m (``agents.world_model``);
3. ``G_m`` sums, over ``horizon`` steps of 0.1 s, the geometric terms of the unified reward along the
   plan: progress along the route preview, speed toward the limit, overspeed, the red light ahead (the
   paper's rule), and a collision (the bus's footprint overlapping a predicted agent's, which ends the
   scenario), then bootstraps with the target critic's soft value of the next state,
   ``G_m = sum_k gamma^k r_k^m + gamma^H V(s')``;
4. the critic regresses on ``(1 - blend) TD + blend Q_w`` (``blend = 0`` is plain SAC).

``V(s')`` is the next state's value the TD target already computed (``(TD - r) / gamma``), so the model
adds lookahead over the horizon without a second pass of the critic; in a steady state both targets agree
(``r / (1 - gamma)``), and they part where the model foresees an interaction the one-step target cannot.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.objectives import SACLoss

from agents.rl.reward import RewardConfig
from agents.rl.world_inputs import INPUT_KEYS
from unicve_sim.constants import CONTROL_TIMESTEP
from unicve_sim.entities.minibus import MinibusSpec

_G = 9.81


def bus_plan(action: torch.Tensor, speed: torch.Tensor, steps: int, spec: MinibusSpec | None = None,
             dt: float = CONTROL_TIMESTEP) -> tuple[torch.Tensor, torch.Tensor]:
    """Positions (B, steps, 2) and speeds (B, steps) of the bus holding ``action`` (B, 3) from ``speed``
    (B,), in its frame at t (rear axle at the origin, x forward): a kinematic model of the simulator's
    minibus (drive and brake forces at the wheels, rolling resistance, the governor, bicycle steering)."""
    spec = spec or MinibusSpec()
    thr, brk, steer = action[..., 0], action[..., 1], action[..., 2]
    drive = thr * spec.drive_torque / spec.wheel_radius
    brake = brk * spec.brake_torque / spec.wheel_radius
    roll = spec.rolling_resistance * spec.mass * _G
    delta = steer * math.radians(spec.max_steer_deg)
    v = speed.clamp(min=0.0)
    x = torch.zeros_like(v)
    y = torch.zeros_like(v)
    yaw = torch.zeros_like(v)
    xs, vs = [], []
    for _ in range(steps):
        # brakes and rolling resistance oppose motion and never push the bus backwards (the clamp)
        acc = (drive - brake - roll - 0.5 * spec.air_density * spec.drag_area * v * v) / spec.mass
        v = (v + acc * dt).clamp(min=0.0, max=spec.max_speed)
        yaw = yaw + v / spec.wheelbase * torch.tan(delta) * dt
        x = x + v * torch.cos(yaw) * dt
        y = y + v * torch.sin(yaw) * dt
        xs.append(torch.stack([x, y], -1))
        vs.append(v)
    return torch.stack(xs, 1), torch.stack(vs, 1)


def _progress_along(points: torch.Tensor, route: torch.Tensor) -> torch.Tensor:
    """Arc length (B, T) of ``points`` (B, T, 2) projected on the polyline ``route`` (B, R, 2)."""
    a, b = route[:, :-1], route[:, 1:]  # (B, R-1, 2)
    seg = b - a
    L = seg.norm(dim=-1).clamp(min=1e-6)
    cum = torch.cat([torch.zeros_like(L[:, :1]), L.cumsum(1)[:, :-1]], 1)
    rel = points[:, :, None, :] - a[:, None]  # (B, T, R-1, 2)
    t = ((rel * seg[:, None]).sum(-1) / (L * L)[:, None]).clamp(0.0, 1.0)
    proj = a[:, None] + t[..., None] * seg[:, None]
    d = (points[:, :, None, :] - proj).norm(dim=-1)
    best = d.argmin(-1, keepdim=True)
    return (cum[:, None] + t * L[:, None]).gather(-1, best).squeeze(-1)


def _discs(centre: torch.Tensor, heading: torch.Tensor, length: torch.Tensor, n: int) -> torch.Tensor:
    """``n`` disc centres covering a box of ``length`` along ``heading`` (..., n, 2)."""
    k = torch.arange(n, dtype=centre.dtype) - (n - 1) / 2
    off = (length / n)[..., None] * k
    return centre[..., None, :] + off[..., None] * torch.stack([torch.cos(heading), torch.sin(heading)], -1)[..., None, :]


class WorldModelReturn:
    """``Q_w`` of a batch: plans from the actions, M predicted scenarios, their discounted returns."""

    def __init__(self, model, horizon: int, gamma: float, reward: RewardConfig | None = None,
                 spec: MinibusSpec | None = None):
        from agents.world_model.data import HORIZON

        if not 1 <= horizon <= HORIZON:
            raise ValueError(f"horizon must be in [1, {HORIZON}] steps, got {horizon!r}")
        self.model = model
        self.horizon = int(horizon)
        self.gamma = float(gamma)
        self.reward = reward or RewardConfig()
        self.spec = spec or MinibusSpec()
        self._model_steps = HORIZON

    @classmethod
    def load(cls, path: str | Path | None, horizon: int, gamma: float, **kw) -> WorldModelReturn:
        from agents.world_model.train import load_checkpoint

        if path is None:
            import assets

            path = Path(assets.__file__).resolve().parent / "world_model" / "jtpwm.pt"
        model, _ = load_checkpoint(path)
        return cls(model, horizon, gamma, **kw)

    @torch.no_grad()
    def scenario_returns(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``G (B, M)`` without the bootstrap, ``alive (B, M)`` (no predicted collision) and ``mu (B, M)``."""
        cfg, spec, H = self.reward, self.spec, self.horizon
        ego = td["ego_state"]
        speed, limit = ego[:, 0], ego[:, 5].clamp(min=0.1)
        plan, v = bus_plan(td["action"], speed, self._model_steps, spec)
        batch = {k: td["wm", k] for k in INPUT_KEYS}
        batch["plan"] = plan
        loc, mu = self.model.predict(batch, use_plan=True)  # (B, M, N, T, 2), (B, M)
        B, M, N = loc.shape[:3]
        plan, v, loc = plan[:, :H], v[:, :H], loc[:, :, :, :H]
        # progress along the route preview (the route's centre every 5 m ahead, from 5 m back)
        ra = td["route_ahead"].reshape(B, -1, 2)
        step5 = ra[:, 1:2] - ra[:, :1]
        route = torch.cat([ra[:, :1] - 2 * step5, ra[:, :1] - step5, ra], 1)
        s = _progress_along(torch.cat([torch.zeros_like(plan[:, :1]), plan], 1), route)
        ds = s[:, 1:] - s[:, :-1]
        r = cfg.progress_per_m * ds + cfg.speed_weight * (v / limit[:, None]).clamp(max=1.0) \
            - cfg.overspeed_per_mps * (v - limit[:, None]).clamp(min=0.0)
        # the paper's red-light rule: red l metres ahead of the front, the plan moves more than l
        stop = td["stop_line_ahead"]
        red = stop[:, 1] > 0.5
        moved = s[:, 1:] - s[:, :1]
        crossed = red[:, None] & (moved >= stop[:, :1])
        first_cross = crossed & ~torch.cat([torch.zeros_like(crossed[:, :1]), crossed[:, :-1]], 1)
        r = r - cfg.red_light * first_cross.float()
        # collisions: the bus's footprint (3 discs) against each predicted agent's (2 discs)
        moves = torch.cat([torch.zeros_like(plan[:, :1]), plan], 1).diff(dim=1)
        bus_head = torch.atan2(moves[..., 1], moves[..., 0])
        centre = plan + (0.5 * spec.length - spec.rear_overhang) * torch.stack([torch.cos(bus_head),
                                                                                  torch.sin(bus_head)], -1)
        bus_d = _discs(centre, bus_head, torch.full_like(bus_head, spec.length), 3)  # (B, H, 3, 2)
        bus_r = math.hypot(spec.length / 6, spec.width / 2)
        size = td["wm", "size"]  # (B, N, 2)
        prev = torch.cat([td["wm", "hist"][:, None, :, -1:, :2].expand(B, M, N, 1, 2), loc[..., :-1, :]], 3)
        step = loc - prev
        head = torch.atan2(step[..., 1], step[..., 0])
        lengths = size[:, None, :, None, 0].expand(B, M, N, H)
        oth_d = _discs(loc, head, lengths, 2)  # (B, M, N, H, 2, 2)
        oth_r = torch.sqrt((size[..., 0] / 4) ** 2 + (size[..., 1] / 2) ** 2)  # (B, N)
        gap = (bus_d[:, None, None, :, :, None, :] - oth_d[:, :, :, :, None, :, :]).norm(dim=-1)  # (B,M,N,H,3,2)
        hit = (gap < bus_r + oth_r[:, None, :, None, None, None]).flatten(-2).any(-1)  # (B, M, N, H)
        valid = td["wm", "valid"].clone()
        valid[:, 0] = False  # slot 0 is the bus itself
        hit = (hit & valid[:, None, :, None]).any(2)  # (B, M, H)
        r = r[:, None].expand(B, M, H) - (cfg.collision + cfg.collision_per_mps * v[:, None]) * hit.float()
        ended = hit.cumsum(-1) > 0
        before = torch.cat([torch.zeros_like(ended[..., :1]), ended[..., :-1]], -1)  # the hit step still counts
        disc = self.gamma ** torch.arange(H, dtype=r.dtype)
        G = (r * (~before).float() * disc).sum(-1)
        return G, ~ended[..., -1], mu

    def __call__(self, td: TensorDictBase, next_value: torch.Tensor, not_done: torch.Tensor) -> torch.Tensor:
        """``Q_w (B,)`` given the target critic's soft value of the next state ``next_value (B,)``."""
        G, alive, mu = self.scenario_returns(td)
        boot = (self.gamma ** self.horizon) * next_value[:, None] * alive.float() * not_done[:, None]
        return (mu * (G + boot)).sum(-1)


class JTPWMSACLoss(SACLoss):
    """SACLoss whose critic target is ``(1 - blend) TD + blend Q_w`` (module docstring)."""

    def __init__(self, *args, world_return: WorldModelReturn, blend: float, **kwargs):
        super().__init__(*args, **kwargs)
        if not 0.0 <= blend <= 1.0:
            raise ValueError(f"blend must be in [0, 1], got {blend!r}")
        self.world_return = world_return
        self.blend = float(blend)
        self.last_q_w: torch.Tensor | None = None

    def _compute_target_v2(self, tensordict) -> torch.Tensor:
        td_target = super()._compute_target_v2(tensordict)
        if self.blend == 0.0:
            return td_target
        with torch.no_grad():
            reward = tensordict.get(("next", "reward")).squeeze(-1)
            not_done = (~tensordict.get(("next", "terminated")).squeeze(-1)).float()
            gamma = self.value_estimator.gamma
            next_value = torch.where(not_done > 0, (td_target - reward) / gamma, torch.zeros_like(td_target))
            q_w = self.world_return(tensordict, next_value, not_done)
            self.last_q_w = q_w
            return (1.0 - self.blend) * td_target + self.blend * q_w


__all__ = ["JTPWMSACLoss", "WorldModelReturn", "bus_plan"]
