"""Pure pursuit steering and a PI speed controller, from observations only (no privileged state).

It reads the route points ahead in the ego frame, the ego state and the next stop line, so the same
driver works in any task and shows what the observation alone is enough for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicve_sim.validation import check_fields


@dataclass(frozen=True)
class PurePursuitConfig:
    wheelbase: float = 4.0
    max_steer_rad: float = np.radians(35.0)
    lookahead_gain_s: float = 0.9  # lookahead distance = gain x speed, clipped below
    lookahead_min_m: float = 6.0
    lookahead_max_m: float = 20.0
    max_lateral_accel: float = 1.6  # m/s^2, sets the cornering speed
    comfort_decel: float = 2.0  # m/s^2, to stop at a red stop line
    stop_margin_m: float = 1.5
    kp: float = 0.5
    ki: float = 0.08
    cruise_fraction: float = 0.9  # of the speed limit

    def __post_init__(self) -> None:
        check_fields(self)


def interpolate_along(points: np.ndarray, distance: float) -> np.ndarray:
    """The point at arc length ``distance`` along a polyline that starts at the origin."""
    pts = np.vstack([[0.0, 0.0], points])
    seg = np.hypot(*np.diff(pts, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if distance >= cum[-1]:
        return pts[-1]
    i = int(np.searchsorted(cum, distance) - 1)
    t = (distance - cum[i]) / max(seg[i], 1e-9)
    return pts[i] + t * (pts[i + 1] - pts[i])


def path_curvature(points: np.ndarray) -> float:
    """Largest curvature of the polyline ahead (heading change per metre)."""
    d = np.diff(points, axis=0)
    h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    ds = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)
    if len(h) < 2:
        return 0.0
    return float(np.max(np.abs(np.diff(h)) / ds[1:]))


class PurePursuitDriver:
    def __init__(self, config: PurePursuitConfig | None = None):
        self.config = config or PurePursuitConfig()
        self._integral = 0.0

    def reset(self, env) -> None:
        self._integral = 0.0
        spec = getattr(getattr(env, "task", None), "bus", None)
        if spec is not None:
            s = spec.spec
            self.config = PurePursuitConfig(**{**self.config.__dict__, "wheelbase": s.wheelbase,
                                               "max_steer_rad": s.max_steer})

    def target_speed(self, speed_limit: float, route: np.ndarray, stop: np.ndarray) -> float:
        c = self.config
        v = c.cruise_fraction * speed_limit
        kappa = path_curvature(route)
        if kappa > 1e-4:
            v = min(v, float(np.sqrt(c.max_lateral_accel / kappa)))
        dist, red, amber = float(stop[0]), stop[1] > 0.5, stop[2] > 0.5
        if (red or amber) and dist > -0.5:
            room = max(dist - c.stop_margin_m, 0.0)
            # On amber, go on if the line cannot be reached comfortably.
            if red or room > 0.5 * v * v / (1.5 * c.comfort_decel):
                v = min(v, float(np.sqrt(2.0 * c.comfort_decel * room)))
        return v

    def steer(self, route: np.ndarray, speed: float) -> float:
        c = self.config
        ld = float(np.clip(c.lookahead_gain_s * speed, c.lookahead_min_m, c.lookahead_max_m))
        gx, gy = interpolate_along(route, ld)
        alpha = np.arctan2(gy, gx)
        delta = np.arctan2(2.0 * c.wheelbase * np.sin(alpha), ld)
        return float(np.clip(delta / c.max_steer_rad, -1.0, 1.0))

    def speed_control(self, v_target: float, v: float) -> tuple[float, float]:
        c = self.config
        err = v_target - v
        self._integral = float(np.clip(self._integral + err * 0.1, -5.0, 5.0))
        u = c.kp * err + c.ki * self._integral
        if v_target < 0.05 and v < 0.3:
            self._integral = 0.0
            return 0.0, 1.0  # hold at standstill
        if u >= 0:
            return float(min(u, 1.0)), 0.0
        return 0.0, float(min(-0.6 * u, 1.0))

    def act(self, timestep) -> np.ndarray:
        obs = timestep.observation
        ego = np.asarray(obs["ego_state"], dtype=float)
        route = np.asarray(obs["route_ahead"], dtype=float).reshape(-1, 2)
        stop = np.asarray(obs["stop_line_ahead"], dtype=float)
        speed, speed_limit = ego[0], ego[5]
        v_target = self.target_speed(speed_limit, route, stop)
        throttle, brake = self.speed_control(v_target, speed)
        return np.array([throttle, brake, self.steer(route, max(speed, 0.0))])
