"""Synthetic benchmark scenes: a small town of boxes with cars, pedestrians and an ego box.

Sensor benchmarks and geometry tests need a scene with the geom mix of the real arena (an infinite road
plane, kerbs, a few hundred buildings, static poles and cones, moving cars and multi-capsule pedestrians,
an ego body in the masked group) without depending on the arena and the entities being finished. Every
geom is named with its semantic prefix so labels can be checked. Layout is drawn from a seeded Generator.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from unicve_sim.constants import GROUP_EGO, GROUP_PEDESTRIAN, GROUP_STATIC, GROUP_VEHICLE

#: ego bus box: origin at the rear-axle centre on the ground, x forward (length 7.0, width 2.2, height 2.9).
EGO_BOX_CENTRE = (2.0, 0.0, 1.6)
EGO_BOX_HALF = (3.5, 1.1, 1.3)
EGO_BODY = "ego"

ROAD_HALF_WIDTH = 7.0
CROSS_ROAD_X = 40.0


@dataclasses.dataclass(frozen=True)
class BenchScene:
    """The MJCF text and what it holds (counts, names) so callers can move things and check labels."""

    xml: str
    n_buildings: int
    car_bodies: tuple[str, ...]
    pedestrian_bodies: tuple[str, ...]
    ego_body: str = EGO_BODY


def _fmt(v) -> str:
    return " ".join(f"{float(x):.4f}" for x in np.atleast_1d(v))


def _check_count(name: str, value: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value <= high:
        raise ValueError(f"{name} must be an integer in [0, {high}], got {value!r}")


def _pedestrian(name: str, x: float, y: float, yaw: float) -> str:
    """A standing pedestrian of 8 primitive geoms (legs, torso, arms, head) on one free body."""
    style = f'group="{GROUP_PEDESTRIAN}" rgba="0.8 0.5 0.3 1"'
    limbs = (("leg_l", "0 0.1 0.08 0 0.1 0.85", 0.07), ("leg_r", "0 -0.1 0.08 0 -0.1 0.85", 0.07),
             ("torso", "0 0 0.98 0 0 1.35", 0.15), ("arm_l", "0 0.24 1.42 0 0.26 1.15", 0.05),
             ("arm_r", "0 -0.24 1.42 0 -0.26 1.15", 0.05), ("fore_l", "0 0.26 1.12 0.05 0.27 0.88", 0.04),
             ("fore_r", "0 -0.26 1.12 0.05 -0.27 0.88", 0.04))
    parts = [f'<geom name="pedestrian_{name}_{part}" type="capsule" fromto="{ends}" size="{r}" {style}/>'
             for part, ends, r in limbs]
    parts.append(f'<geom name="pedestrian_{name}_head" type="sphere" pos="0 0 1.62" size="0.11" {style}/>')
    quat = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
    return (f'<body name="pedestrian_{name}" pos="{x:.3f} {y:.3f} 0" quat="{_fmt(quat)}">'
            f'<freejoint/>{"".join(parts)}</body>')


def _car(name: str, x: float, y: float, yaw: float) -> str:
    """A car as a lower body box and a cabin box on one free body."""
    g = f'group="{GROUP_VEHICLE}" rgba="0.2 0.3 0.8 1"'
    quat = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
    return (f'<body name="vehicle_{name}" pos="{x:.3f} {y:.3f} 0" quat="{_fmt(quat)}"><freejoint/>'
            f'<geom name="vehicle_{name}_body" type="box" pos="0 0 0.65" size="2.25 0.9 0.4" {g}/>'
            f'<geom name="vehicle_{name}_cabin" type="box" pos="-0.3 0 1.3" size="1.2 0.85 0.3" {g}/>'
            f'</body>')


def bench_scene(rng: np.random.Generator, n_buildings: int = 200, n_cars: int = 10,
                n_pedestrians: int = 6, ego_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> BenchScene:
    """A town along an east-west road with a cross road at x = 40 m; the ego box sits at ``ego_pose``.

    Buildings are boxes 6-30 m wide, 4-40 m tall, drawn outside the two road corridors within 160 m.
    Cars stand in the lanes (y = +-1.75, +-5.25) from 60 m behind to 70 m ahead of the ego, clear of it;
    pedestrians stand on the kerbs or on the road 4-25 m from the ego, where the near-field units see them.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy Generator, got {rng!r}")
    _check_count("n_buildings", n_buildings, 2000)
    _check_count("n_cars", n_cars, 100)
    _check_count("n_pedestrians", n_pedestrians, 100)
    if len(ego_pose) != 3 or not all(math.isfinite(float(v)) for v in ego_pose):
        raise ValueError(f"ego_pose must be three finite numbers (x, y, yaw), got {ego_pose!r}")

    ground = f'<geom name="road_ground" type="plane" size="0 0 1" group="{GROUP_STATIC}" rgba=".3 .3 .3 1"/>'
    static = [ground]
    # Kerbs along both sides of the main road, split at the cross road.
    for side in (-1, 1):
        for i, (x0, x1) in enumerate(((-200.0, CROSS_ROAD_X - ROAD_HALF_WIDTH),
                                      (CROSS_ROAD_X + ROAD_HALF_WIDTH, 200.0))):
            cx, hx = 0.5 * (x0 + x1), 0.5 * (x1 - x0)
            static.append(f'<geom name="sidewalk_{"n" if side > 0 else "s"}{i}" type="box" '
                          f'pos="{cx:.2f} {side * (ROAD_HALF_WIDTH + 1.5):.2f} 0.075" '
                          f'size="{hx:.2f} 1.5 0.075" '
                          f'group="{GROUP_STATIC}" rgba="0.6 0.6 0.6 1"/>')
    placed = 0
    attempts = 0
    while placed < n_buildings:
        attempts += 1
        if attempts > 100 * max(n_buildings, 1):
            raise ValueError(f"could not place n_buildings={n_buildings} without overlapping the roads")
        hx, hy = rng.uniform(3.0, 15.0, size=2)
        hz = rng.uniform(2.0, 20.0)
        x, y = rng.uniform(-160.0, 160.0, size=2)
        yaw = float(rng.choice([0.0, rng.uniform(-0.3, 0.3)]))
        ext_x = abs(hx * math.cos(yaw)) + abs(hy * math.sin(yaw))
        ext_y = abs(hx * math.sin(yaw)) + abs(hy * math.cos(yaw))
        margin = ROAD_HALF_WIDTH + 3.5
        if abs(y) - ext_y < margin or abs(x - CROSS_ROAD_X) - ext_x < margin:
            continue
        quat = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        static.append(f'<geom name="building_{placed:03d}" type="box" pos="{x:.2f} {y:.2f} {hz:.2f}" '
                      f'size="{hx:.2f} {hy:.2f} {hz:.2f}" quat="{_fmt(quat)}" group="{GROUP_STATIC}" '
                      f'rgba="0.7 0.65 0.6 1"/>')
        placed += 1
    # Signal poles (static cylinders) at the cross-road corners and cones (static obstacles) near the ego.
    for i, (px, py) in enumerate(((CROSS_ROAD_X - 8.5, 8.5), (CROSS_ROAD_X + 8.5, -8.5),
                                  (CROSS_ROAD_X - 8.5, -8.5), (CROSS_ROAD_X + 8.5, 8.5))):
        static.append(f'<geom name="signal_pole{i}" type="cylinder" pos="{px} {py} 2.5" size="0.1 2.5" '
                      f'group="{GROUP_STATIC}" rgba="0.2 0.2 0.2 1"/>')
    for i, (px, py) in enumerate(((9.0, 3.0), (11.0, 3.2), (-6.0, -3.0), (14.0, -2.5))):
        static.append(f'<geom name="obstacle_cone{i}" type="cylinder" pos="{px} {py} 0.35" size="0.15 0.35" '
                      f'group="{GROUP_VEHICLE}" rgba="1 0.4 0 1"/>')

    ex, ey, eyaw = (float(v) for v in ego_pose)

    def near_ego(x: float, y: float, margin: float) -> bool:
        """Whether (x, y) lies within ``margin`` of the ego box's footprint."""
        dx, dy = x - ex, y - ey
        lx = math.cos(eyaw) * dx + math.sin(eyaw) * dy - EGO_BOX_CENTRE[0]
        ly = -math.sin(eyaw) * dx + math.cos(eyaw) * dy - EGO_BOX_CENTRE[1]
        return abs(lx) < EGO_BOX_HALF[0] + margin and abs(ly) < EGO_BOX_HALF[1] + margin

    bodies = []
    lanes = (-5.25, -1.75, 1.75, 5.25)
    car_names = []
    for i in range(n_cars):
        for _ in range(1000):
            lane = lanes[rng.integers(len(lanes))]
            x = ex + float(rng.uniform(-60.0, 70.0))
            clear_ego = not near_ego(x, lane, 3.0)
            clear_cars = all(abs(x - cx) > 6.0 or abs(lane - cy) > 1.0 for cx, cy in
                             ((c[1], c[2]) for c in car_names))
            if clear_ego and clear_cars:
                break
        else:
            raise ValueError(f"could not place n_cars={n_cars} in the lanes")
        yaw = 0.0 if lane < 0 else math.pi
        car_names.append((f"car{i:02d}", x, lane, yaw))
    for name, x, y, yaw in car_names:
        bodies.append(_car(name, x, y, yaw))
    ped_names = []
    for i in range(n_pedestrians):
        for _ in range(1000):
            r = rng.uniform(4.0, 25.0)
            a = rng.uniform(-math.pi, math.pi)
            x, y = ex + 2.0 + r * math.cos(a), ey + r * math.sin(a)
            if i % 2 == 0:  # on a kerb
                y = math.copysign(ROAD_HALF_WIDTH + rng.uniform(0.5, 2.5), y)
            if not near_ego(x, y, 0.5):
                break
        else:
            raise ValueError(f"could not place n_pedestrians={n_pedestrians} around the ego")
        ped_names.append(f"p{i}")
        bodies.append(_pedestrian(f"p{i}", x, y, rng.uniform(-math.pi, math.pi)))

    equat = (math.cos(0.5 * eyaw), 0.0, 0.0, math.sin(0.5 * eyaw))
    ego = (f'<body name="{EGO_BODY}" pos="{ex:.3f} {ey:.3f} 0" quat="{_fmt(equat)}"><freejoint/>'
           f'<geom name="ego_hull" type="box" pos="{_fmt(EGO_BOX_CENTRE)}" size="{_fmt(EGO_BOX_HALF)}" '
           f'group="{GROUP_EGO}" rgba="0.9 0.9 0.85 1"/></body>')
    xml = ('<mujoco model="bench_town"><option timestep="0.005"/>'
           '<worldbody>' + "".join(static) + "".join(bodies) + ego + '</worldbody></mujoco>')
    return BenchScene(xml=xml, n_buildings=placed,
                      car_bodies=tuple(f"vehicle_{c[0]}" for c in car_names),
                      pedestrian_bodies=tuple(f"pedestrian_{p}" for p in ped_names))
