"""NPC traffic: the car entity, IDM, MOBIL, the lane table, and the fleet controller in small scenes."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

import tasks
from tasks.base import DrivingTask, DrivingTaskConfig
from unicve_sim.behaviours import idm
from unicve_sim.behaviours.idm import IDMParams
from unicve_sim.behaviours.lane_table import LaneTable
from unicve_sim.behaviours.mobil import MobilParams, decide
from unicve_sim.behaviours.traffic import sample_driver_params
from unicve_sim.constants import GROUP_VEHICLE, Semantic, semantic_of_geom_name
from unicve_sim.entities.arena import TownArena
from unicve_sim.entities.car import TRUCK, Car, CarSpec, Fleet
from unicve_sim.env import DrivingEnvironment
from unicve_sim.metrics import InfractionType
from unicve_sim.road import build_town

NET = build_town(0)


# -- IDM and MOBIL ---------------------------------------------------------------------------------------------
def test_idm_free_road_and_equilibrium():
    p = IDMParams()
    assert idm.free_road(0.0, 14.0, p) == pytest.approx(1.5)
    assert idm.free_road(14.0, 14.0, p) == pytest.approx(0.0)
    assert idm.acceleration(10.0, 14.0, np.inf, 0.0, p) == pytest.approx(1.5 * (1 - (10 / 14) ** 4))
    # equilibrium gap at speed v behind a leader at v: s_e = s* / sqrt(1 - (v/v0)^4)
    v, v0 = 10.0, 14.0
    s_eq = (2.0 + v * 1.5) / np.sqrt(1 - (v / v0) ** 4)
    assert idm.acceleration(v, v0, s_eq, v, p) == pytest.approx(0.0, abs=1e-9)
    # closing on a stopped car brakes, and harder when closer
    a_far, a_near = idm.acceleration(10.0, 14.0, np.array([40.0, 20.0]), 0.0, p)
    assert a_near < a_far < 0.0
    assert idm.acceleration(10.0, 14.0, 0.01, 0.0, p) == pytest.approx(-idm.MAX_DECEL)
    # vectorised over drivers
    pv = IDMParams(time_headway=np.array([1.0, 2.0]), min_gap=2.0, max_accel=1.5, comfort_decel=2.0)
    a = idm.acceleration(np.array([10.0, 10.0]), 14.0, np.array([25.0, 25.0]), 10.0, pv)
    assert a[0] > a[1]


@pytest.mark.parametrize("field, bad", [("time_headway", 0.0), ("min_gap", -1.0), ("max_accel", np.nan),
                                        ("comfort_decel", -2.0)])
def test_idm_params_reject_bad_values(field, bad):
    with pytest.raises(ValueError, match=field):
        IDMParams(**{field: bad})


def test_mobil_incentive_politeness_and_safety():
    p = MobilParams(politeness=0.5, threshold=0.1, safe_decel=4.0, keep_right_bias=0.2)
    # own gain 1.0, followers lose 0.2 in all: incentive 1.0 - 0.1 - 0.2 (moving left) = 0.7 > 0.1
    go, inc = decide(0.0, 1.0, 0.0, -0.2, 0.0, 0.0, p, toward_right=False)
    assert go and inc == pytest.approx(0.7)
    go, inc = decide(0.0, 1.0, 0.0, -0.2, 0.0, 0.0, p, toward_right=True)
    assert go and inc == pytest.approx(1.1)
    # the new follower would brake at 5 m/s^2: unsafe, whatever the gain
    go, _ = decide(0.0, 3.0, 0.0, -5.0, 0.0, 0.0, p, toward_right=True)
    assert not go
    # a selfish driver ignores the followers' losses
    go_selfish, _ = decide(0.0, 0.5, 0.0, -2.0, 0.0, 0.0, MobilParams(politeness=0.0), toward_right=False)
    go_polite, _ = decide(0.0, 0.5, 0.0, -2.0, 0.0, 0.0, MobilParams(politeness=0.5), toward_right=False)
    assert go_selfish and not go_polite


def test_driver_params_are_seeded_and_in_range():
    a = sample_driver_params(np.random.default_rng(7), 200, aggressive_fraction=0.3)
    b = sample_driver_params(np.random.default_rng(7), 200, aggressive_fraction=0.3)
    assert np.array_equal(a.idm.time_headway, b.idm.time_headway)
    agg = ~a.reacts_to_bus
    assert 0.15 < agg.mean() < 0.45
    T = a.idm.time_headway
    assert np.all((T[~agg] >= 1.2) & (T[~agg] <= 1.8)) and np.all((T[agg] >= 0.8) & (T[agg] <= 1.2))
    assert np.all((a.idm.min_gap >= 1.0) & (a.idm.min_gap <= 2.5))
    assert np.all((a.critical_gap_s[~agg] >= 4.0) & (a.critical_gap_s[~agg] <= 6.0))
    with pytest.raises(ValueError, match="aggressive_fraction"):
        sample_driver_params(np.random.default_rng(0), 3, aggressive_fraction=1.5)
    with pytest.raises(ValueError, match="Generator"):
        sample_driver_params(np.random.RandomState(0), 3)


# -- the lane table ---------------------------------------------------------------------------------------------
def test_lane_table_projection_matches_the_road_module():
    table = LaneTable(NET)
    rng = np.random.default_rng(1)
    pts = np.concatenate([rng.uniform(-40, 40, (150, 2)), rng.uniform([-450, -60], [320, 450], (150, 2))])
    prj = table.project(pts)
    near = table.project(pts, radius=8.0)
    for i, lid in enumerate(table.ids):
        f = NET.lanes[lid].path.project(pts)
        inside = (prj.s[:, i] >= 0) & (prj.s[:, i] <= table.length[i])
        assert np.allclose(prj.s[inside, i], f.s[inside], atol=1e-9)
        assert np.allclose(prj.d[inside, i], f.d[inside], atol=1e-9)
        close = inside & (np.abs(prj.d[:, i]) < 5.0)
        assert np.allclose(near.s[close, i], prj.s[close, i])  # the radius filter keeps what is near
        s = np.linspace(0, table.length[i], 9)
        assert np.allclose(table.pose_at(np.full(9, i), s)[:, :2], NET.lanes[lid].path.pose_at(s)[:, :2])


def test_lane_table_extends_lanes_past_their_ends():
    table = LaneTable(NET)
    i = table.lane_index("south/f1")  # x = 1.75 from y = -300 to -15, heading north
    prj = table.project(np.array([[1.75, -310.0], [2.75, -5.0]]))
    assert prj.s[0, i] == pytest.approx(-10.0) and prj.d[0, i] == pytest.approx(0.0, abs=1e-9)
    assert prj.s[1, i] == pytest.approx(295.0) and prj.d[1, i] == pytest.approx(-1.0)
    assert table.pose_at(i, 300.0)[:2] == pytest.approx([1.75, 0.0])
    with pytest.raises(ValueError, match="no_such_lane"):
        table.lane_index("no_such_lane")


def test_conflicts_left_turns_give_way():
    c = LaneTable(NET).conflicts
    t = LaneTable(NET)

    def row(a, b):
        k = np.flatnonzero((c.lane == t.index[a]) & (c.other_lane == t.index[b]))
        assert len(k) == 1, (a, b)
        return int(k[0])

    r = row("j1:north/b1>east/f1", "j1:south/f1>north/f1")  # permissive left vs oncoming straight
    assert c.yields[r] and not c.other_yields[r]
    r = row("j1:south/f1>north/f1", "j1:north/b1>east/f1")
    assert not c.yields[r] and c.other_yields[r]
    r = row("j1:south/f1>west/f0", "j1:north/b0>west/f0")  # merge: left gives way to right
    assert c.yields[r]
    r = row("j1:south/f0>north/f0", "j1:east/b0>west/f0")  # crossing streams of two phases: the signal decides
    assert not c.yields[r] and not c.other_yields[r]
    # a straight movement and a turn from the same lane diverge: no conflict
    assert not np.any((c.lane == t.index["j1:south/f1>north/f1"]) & (c.other_lane == t.index["j1:south/f1>west/f1"]))


# -- the car entity --------------------------------------------------------------------------------------------
def _scene(n_cars: int, specs=None):
    arena = TownArena(NET)
    fleet = Fleet(specs or [CarSpec()] * n_cars)
    fleet.attach(arena)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    return arena, fleet, physics


def test_car_geoms_are_vehicles_with_one_collision_box():
    _, fleet, physics = _scene(0, [CarSpec(), TRUCK])
    m = physics.model
    for car in fleet.cars:
        ids = physics.bind(car.mjcf_model.find_all("geom")).element_id
        names = [m.geom(int(g)).name for g in ids]
        assert all(n.split("/")[-1].startswith("vehicle_") for n in names)
        assert all(semantic_of_geom_name(n) == Semantic.VEHICLE for n in names)
        assert np.all(m.geom_group[ids] == GROUP_VEHICLE)
        colliding = [n for g, n in zip(ids, names) if m.geom_contype[g] or m.geom_conaffinity[g]]
        assert colliding == [f"{car.name}/vehicle_body"]
        body = physics.bind(car.mjcf_model.find("body", "chassis")).element_id
        assert m.body_subtreemass[body] == pytest.approx(car.spec.mass)  # finite mass, not mocap
        assert m.body_mocapid[body] == -1
    assert fleet.names == ("vehicle_car_00", "vehicle_truck_00")
    with pytest.raises(ValueError, match="kind"):
        CarSpec(kind="bike")
    with pytest.raises(ValueError, match="wheelbase"):
        CarSpec(wheelbase=5.0)
    with pytest.raises(ValueError, match="index"):
        Car(CarSpec(), index=-1)


def test_velocity_actuators_drive_the_body_frame():
    _, fleet, physics = _scene(2)
    fleet.set_state(physics, np.arange(2), np.array([[-200.0, 200.0, 0.3], [-170.0, 200.0, -1.0]]), np.zeros(2))
    physics.forward()
    for _ in range(400):  # 2 s
        fleet.command(physics, np.array([8.0, 5.0]), np.array([0.2, 0.0]))
        physics.step()
    pose, vel, size = fleet.read(physics)
    fwd = vel[:, 0] * np.cos(pose[:, 2]) + vel[:, 1] * np.sin(pose[:, 2])
    lat = -vel[:, 0] * np.sin(pose[:, 2]) + vel[:, 1] * np.cos(pose[:, 2])
    assert fwd == pytest.approx([8.0, 5.0], abs=0.05)
    assert np.abs(lat).max() < 0.2  # tyres: little side slip
    assert pose[0, 2] == pytest.approx(0.3 + 0.2 * 2.0, abs=0.02)
    assert np.allclose(size, [[4.5, 1.8], [4.5, 1.8]])


def test_cars_collide_with_each_other_through_contacts():
    _, fleet, physics = _scene(2)
    fleet.set_state(physics, np.arange(2), np.array([[-200.0, 200.0, 0.0], [-196.0, 200.0, 0.0]]), np.zeros(2))
    physics.forward()
    body = [physics.bind(c.mjcf_model.find("geom", "vehicle_body")).element_id for c in fleet.cars]
    pairs = {(int(a), int(b)) for a, b in zip(physics.data.contact.geom1, physics.data.contact.geom2)}
    assert (min(body), max(body)) in pairs  # 0.5 m of overlap
    for _ in range(200):
        fleet.command(physics, np.zeros(2), np.zeros(2))
        physics.step()
    pose, _, _ = fleet.read(physics)
    assert pose[1, 0] - pose[0, 0] > 4.45  # pushed apart


def test_physics_cost_per_car_is_small():
    """Per physics step and per car (the fleet entity must scale to 40 cars for benchmarks)."""
    def cost(n):
        _, fleet, physics = _scene(n)
        if n:
            x = np.arange(n) % 8 * 30.0 - 330.0
            y = np.arange(n) // 8 * 30.0 + 150.0
            fleet.set_state(physics, np.arange(n), np.stack([x, y, np.zeros(n)], 1), np.full(n, 5.0))
        physics.forward()
        m, d = physics.model.ptr, physics.data.ptr
        mujoco.mj_step(m, d, 50)
        t = time.process_time()
        mujoco.mj_step(m, d, 400)
        return (time.process_time() - t) / 400
    per_car = (cost(40) - cost(0)) / 40 * 1e6
    print(f"physics cost per NPC car: {per_car:.2f} us per step")
    assert per_car < 15.0


# -- the controller in small scenes ----------------------------------------------------------------------------
class _Scene(DrivingTask):
    """A test scene with two cars; ``setup(task, physics)`` (set per test) places them each episode."""

    name = "traffic_scene"

    def __init__(self, route, start_s, offset):
        self.setup = None
        super().__init__(DrivingTaskConfig(route_lanes=route, start_s=start_s,
                                           signal_offset_range_s=(offset, offset)))

    def build_scene(self):
        self.add_traffic([CarSpec()] * 2)

    def initialize_scene(self, physics, random_state):
        self.setup(self, physics)


_ENVS: dict[str, DrivingEnvironment] = {}
#: the boulevard, its crosswalk signal red for the first 13 s; J1, north-south green for the first 25 s
_SCENES = {"blvd": (("blvd/f0",), 20.0, 47.0), "j1": (("south/f1",), 10.0, 0.0)}


def _run(scene, setup, steps, every=None, action=(0.0, 1.0, 0.0)):
    """Reset the shared scene environment with ``setup`` and step it; ``every(task)`` is logged per step."""
    if scene not in _ENVS:
        _ENVS[scene] = DrivingEnvironment(_Scene(*_SCENES[scene]), random_state=0,
                                          strip_singleton_obs_buffer_dim=True)
    env = _ENVS[scene]
    env.task.setup = setup
    env.reset()
    log = []
    for _ in range(steps):
        env.step(np.array(action))
        if every is not None:
            log.append(every(env.task))
    return env.task, log


def _lane_state(task, i):
    info = task.traffic.info
    return task.traffic.lanes.ids[info.lane[i]], float(info.lane_s[i]), float(info.speed[i])


def test_follower_stops_behind_a_stopped_car():
    def setup(task, physics):
        tr = task.traffic
        tr.spawn(physics, 0, ["blvd/f0"], 300.0, 0.0, extend=False)
        tr.spawn(physics, 1, ["blvd/f0"], 200.0, 12.0, extend=False)
        tr.v0_override[0] = 0.0
        tr.params.lane_changes[:] = False

    task, log = _run("blvd", setup, 150, every=lambda t: (t.traffic.info.leader_gap[1], t.traffic.info.speed[1]))
    gaps = np.array([g for g, _ in log])
    gap, v = log[-1]
    s0 = float(task.traffic.params.idm.min_gap[1])
    assert v < 0.05 and s0 - 0.2 < gap < s0 + 1.0  # at rest about s0 behind the leader
    assert gaps.min() > s0 - 0.3  # never closer
    assert task.traffic.info.leader[1] == 0


def test_cars_stop_at_red_and_go_on_green():
    def setup(task, physics):
        task.traffic.spawn(physics, 0, ["blvd/f0"], 100.0, 10.0, extend=False)
        task.traffic.park(physics, 1)

    line = NET.stop_lines["stop:blvd/f0"].s
    _, log = _run("blvd", setup, 200, every=lambda t: (*_lane_state(t, 0)[1:], t.world.signal_state("blvd_cw")))
    s, v, state = map(np.array, zip(*log))
    red = state == 0
    front = s + 2.25
    assert np.all(front[red] < line) and np.any(red & (v < 0.05))  # waits before the line
    assert front[-1] > line + 10.0 and v[-1] > 4.0  # and drives on after green


def test_left_turn_gives_way_to_oncoming_traffic():
    lt = LaneTable(NET)
    c = lt.conflicts
    r = int(np.flatnonzero((c.lane == lt.index["j1:north/b1>east/f1"]) &
                           (c.other_lane == lt.index["j1:south/f1>north/f1"]))[0])
    s_turn, s_straight = float(c.s[r]), float(c.other_s[r])

    def setup(task, physics):
        tr = task.traffic
        tr.spawn(physics, 0, ["north/b1", "j1:north/b1>east/f1", "east/f1"], 265.0, 7.0, extend=False)
        tr.spawn(physics, 1, ["south/f1", "j1:south/f1>north/f1", "north/f1"], 240.0, 11.0, extend=False)
        tr.params.critical_gap_s[:] = 5.0

    _, log = _run("j1", setup, 160, every=lambda t: [_lane_state(t, i) for i in (0, 1)])
    t_turn = next(k for k, st in enumerate(log) if st[0][0] == "j1:north/b1>east/f1" and st[0][1] + 2.25 > s_turn)
    t_straight = next(k for k, st in enumerate(log) if st[1][0] == "j1:south/f1>north/f1" and st[1][1] > s_straight)
    assert t_straight < t_turn  # the oncoming car reached the shared zone first
    assert min(st[0][2] for st in log[:t_straight]) < 3.0  # the turner slowed to let it by
    assert log[-1][0][0] == "east/f1"  # and then turned


@pytest.mark.parametrize("cooperative", [True, False])
def test_only_cooperative_drivers_yield_to_a_bus_jutting_into_their_lane(cooperative):
    # the bus stands in the kerb lane 1.6 m left of its centre: its side is 0.95 m into the next lane
    def setup(task, physics):
        x, y = task.route.path.to_world(120.0, 1.6)
        task.bus.set_pose(physics, float(x), float(y), 0.0, 0.0)
        task.traffic.spawn(physics, 0, ["blvd/f1"], 70.0, 10.0, extend=False)
        task.traffic.park(physics, 1)
        task.traffic.params.lane_changes[:] = False
        task.traffic.params.reacts_to_bus[:] = cooperative

    task, log = _run("blvd", setup, 120, every=lambda t: _lane_state(t, 0)[1:])
    s, v = map(np.array, zip(*log))
    hit = [i for i in task.all_infractions() if i.type is InfractionType.COLLISION_VEHICLE]
    if cooperative:
        assert not hit and v[-1] < 0.1 and s[-1] < 120.0 - 5.0  # waits behind the bus
    else:
        assert hit  # drives on and scrapes the bus


def test_a_fast_car_overtakes_a_slow_one_when_the_lane_is_free():
    def setup(task, physics):
        tr = task.traffic
        tr.spawn(physics, 0, ["blvd/f0"], 300.0, 5.0, extend=False)
        tr.spawn(physics, 1, ["blvd/f0"], 260.0, 11.0, extend=False)
        tr.v0_override[0] = 5.0
        tr.params.lane_changes[0] = False

    _, log = _run("blvd", setup, 160, every=lambda t: [_lane_state(t, i) for i in (0, 1)])
    lanes = [st[1][0] for st in log]
    assert "blvd/f1" in lanes  # moved over
    k = lanes.index("blvd/f1")
    assert any(st[1][1] > st[0][1] + 10.0 for st in log[k:])  # and passed


def test_a_plan_longer_than_the_horizon_is_followed_to_its_end():
    from unicve_sim.road import BUS_ROUTE_LANES

    def setup(task, physics):
        task.traffic.spawn(physics, 0, list(BUS_ROUTE_LANES), 280.0, 8.0, extend=False)
        task.traffic.park(physics, 1)

    task, log = _run("j1", setup, 8, every=lambda t: _lane_state(t, 0)[0])
    tr = task.traffic
    assert log[-1] == BUS_ROUTE_LANES[1]  # into the junction ...
    # ... with the seventh lane of the given plan (beyond the six-lane horizon) now in the plan
    assert [tr.lanes.ids[i] for i in tr.plan[0] if i >= 0] == list(BUS_ROUTE_LANES[1:])


def test_cars_leave_at_dead_ends_and_respawn_at_entries():
    import dataclasses

    def setup(task, physics):
        tr = task.traffic
        tr.config = dataclasses.replace(tr.config, respawn=True)
        tr.spawn(physics, 0, ["east/f0"], 278.0, 8.0, extend=False)  # 7 m before the town's edge
        tr.park(physics, 1)

    task, log = _run("j1", setup, 30, every=lambda t: (bool(t.traffic.active[0]), _lane_state(t, 0)))
    tr = task.traffic
    gone = [k for k, (active, _) in enumerate(log) if not active]
    assert gone, "the car never left the town"
    back = [k for k, (active, _) in enumerate(log) if active and k > gone[0]]
    assert back, "it never came back"
    lane, s, _ = log[back[0]][1]
    assert not tr.lanes.predecessors[tr.lanes.index[lane]] and s < 15.0  # at the start of an entry lane
    tr.config = dataclasses.replace(tr.config, respawn=False)


def test_prediction_follows_the_plan_through_a_turn():
    def setup(task, physics):
        task.traffic.spawn(physics, 0, ["south/f0", "j1:south/f0>east/f0", "east/f0"], 280.0, 6.0,
                           extend=False)
        task.traffic.park(physics, 1)

    task, _ = _run("j1", setup, 1)
    w = task.world
    times = np.array([0.0, 2.0, 4.0, 6.0])
    p = task.traffic.predict(w, times)[0]
    lt = task.traffic.lanes
    mine = [lt.index["j1:south/f0>east/f0"], lt.index["east/f0"]]
    for xy in p[1:]:
        prj = lt.project(xy[None])
        assert np.min(np.abs(prj.d[0, mine])) < 0.3  # on the turn or the lane after it, not straight ahead
    assert p[-1][0] > 10.0 and p[-1][1] < -4.0  # into the east arm
    assert np.all(np.isnan(task.traffic.predict(w, times)[1]))  # a parked car has no prediction


def test_same_seed_same_traffic():
    task = tasks.make_task("right_turn")

    def traj(env):
        env.reset()
        out = []
        for _ in range(15):
            env.step([0.0, 1.0, 0.0])
            out.append(env.task.world.actor_pose.copy())
        return np.array(out)

    envs = [DrivingEnvironment(task, random_state=4, strip_singleton_obs_buffer_dim=True) for _ in range(2)]
    a = traj(envs[0])
    b = traj(envs[1])
    c = traj(envs[1])  # the next episode draws a new scene
    assert np.array_equal(a, b)
    assert not np.array_equal(b, c)


def test_a_vehicle_told_to_stand_stays_where_it_stands():
    """v0_override 0 (the narrow road's parked truck, the bay's other bus): no lurch from rest."""
    p = IDMParams()
    np.testing.assert_array_equal(idm.free_road(np.array([0.0, 0.0]), np.array([0.0, 5e-4]), p), [0.0, 0.0])
    assert idm.free_road(np.array([0.2]), np.array([0.0]), p)[0] == -idm.MAX_DECEL
    env = tasks.load("narrow_road_encounter", seed=1000000)
    env.reset()
    task = env.task
    sc = next(s for s in task.scenarios if s.name == "narrow_road")
    i = list(task._world.actor_names).index(task.fleet.names[sc.truck])
    start = task._world.actor_pose[i].copy()
    for _ in range(300):  # 30 s with the bus braking at its start
        env.step(np.array([0.0, 1.0, 0.0]))
        assert abs(task.traffic.v_cmd[sc.truck]) == 0.0
    assert np.hypot(*(task._world.actor_pose[i, :2] - start[:2])) < 0.01
    env.close()
