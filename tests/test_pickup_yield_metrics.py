"""The pickup and yielding monitors (pure numpy) and the crosswalk's actuated signal, on scripted numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tasks.scenarios.crosswalk import CrosswalkSignal
from unicve_sim.metrics.pickups import PickupConfig, PickupMonitor
from unicve_sim.metrics.yielding import CrosswalkZone, YieldMonitor, conflicts
from unicve_sim.road.signals import AMBER, GREEN, RED

BAY = (150.0, 190.0)
OFFSET = -3.25
DOOR_X = 4.6  # door ahead of the rear axle
FRONT_X = 5.4


def _drive(mon: PickupMonitor, rear_axle: np.ndarray, d: np.ndarray, v: np.ndarray, passenger_s, signalled,
           at_door, dt: float = 0.1, t0: float = 0.0):
    """Feed a trajectory (rear-axle s, d, speed per step); signalled / at_door are callables of the step."""
    events = []
    for k, (s, dd, vv) in enumerate(zip(rear_axle, d, v)):
        step = mon.update(t0 + k * dt, s - 1.6, s + FRONT_X, s + DOOR_X, dd, vv, np.asarray(passenger_s),
                          np.asarray(signalled(k)), np.asarray(at_door(k)))
        events.extend(step.events)
    return events


def _stop_then_leave(halt_s: float, halt_steps: int, d_halt: float = OFFSET):
    """Approach at 8 m/s, halt at ``halt_s`` for ``halt_steps``, leave at 8 m/s past the bay."""
    approach = np.arange(100.0, halt_s, 0.8)
    leave = np.arange(halt_s, 230.0, 0.8)[1:]
    s = np.concatenate([approach, np.full(halt_steps, halt_s), leave])
    d = np.concatenate([np.zeros(len(approach)), np.full(halt_steps, d_halt), np.zeros(len(leave))])
    v = np.concatenate([np.full(len(approach), 8.0), np.zeros(halt_steps), np.full(len(leave), 8.0)])
    return s, d, v, len(approach)


def test_a_pickup_needs_the_bay_the_dwell_and_the_passenger_at_the_door():
    mon = PickupMonitor(PickupConfig(BAY, OFFSET), 1)
    s, d, v, n0 = _stop_then_leave(170.0, 60)  # halted 6 s
    door_from = n0 + 45  # the passenger reaches the door 4.5 s into the halt
    events = _drive(mon, s, d, v, [178.0], lambda k: [k >= 20], lambda k: [n0 <= k < n0 + 60 and k >= door_from])
    kinds = [e.kind for e in events]
    assert kinds == ["pickup"]
    e = events[0]
    assert e.time_s == pytest.approx(door_from * 0.1)
    assert e.details["time_to_pickup_s"] == pytest.approx((door_from - 20) * 0.1)
    assert e.details["dwell_s"] >= 3.0
    summ = mon.summary()
    assert summ["requests"] == 1 and summ["pickups"] == 1 and summ["missed_pickups"] == 0
    assert summ["pickup_success"] is True and summ["unneeded_stops"] == 0


def test_at_the_door_before_the_dwell_counts_at_the_dwell():
    mon = PickupMonitor(PickupConfig(BAY, OFFSET, dwell_s=3.0), 1)
    s, d, v, n0 = _stop_then_leave(170.0, 50)
    events = _drive(mon, s, d, v, [175.0], lambda k: [True], lambda k: [k >= n0])
    assert [e.kind for e in events] == ["pickup"]
    assert events[0].time_s == pytest.approx((n0 + 30) * 0.1)


@pytest.mark.parametrize("case", ["short_dwell", "in_the_lane", "too_far", "never_at_door"])
def test_no_pickup_then_missed_when_the_bus_leaves(case):
    halt_steps = 20 if case == "short_dwell" else 60
    d_halt = 0.0 if case == "in_the_lane" else OFFSET
    passenger = 150.5 if case == "too_far" else 176.0
    mon = PickupMonitor(PickupConfig(BAY, OFFSET), 1)
    s, d, v, n0 = _stop_then_leave(172.0, halt_steps, d_halt)
    events = _drive(mon, s, d, v, [passenger], lambda k: [k >= 5],
                    lambda k: [case != "never_at_door" and n0 <= k < n0 + halt_steps])
    assert [e.kind for e in events] == ["missed_pickup"]  # once, when the rear passes the bay's end
    assert mon.summary()["missed_pickups"] == 1 and mon.summary()["pickup_success"] is False


def test_driving_past_a_hailer_is_one_missed_pickup_and_nobody_asking_is_nothing():
    s = np.arange(100.0, 240.0, 1.0)
    for signalled, expect in ((True, ["missed_pickup"]), (False, [])):
        mon = PickupMonitor(PickupConfig(BAY, OFFSET), 2)
        events = _drive(mon, s, np.zeros(len(s)), np.full(len(s), 10.0), [170.0, 180.0],
                        lambda k, sig=signalled: [sig and k > 10, False], lambda k: [False, False])
        assert [e.kind for e in events] == expect
        assert [e.index for e in events] == ([0] if signalled else [])


def test_halting_at_the_stop_with_nobody_asking_is_one_unneeded_stop():
    mon = PickupMonitor(PickupConfig(BAY, OFFSET, unneeded_stop_s=3.0), 1)
    s, d, v, n0 = _stop_then_leave(170.0, 80)
    events = _drive(mon, s, d, v, [175.0], lambda k: [False], lambda k: [False])
    assert [e.kind for e in events] == ["unneeded_stop"]
    assert events[0].time_s == pytest.approx((n0 + 30) * 0.1)
    # the same halt in the lane beside the platform is not a stop at the stop (a queue, a leader)
    mon = PickupMonitor(PickupConfig(BAY, OFFSET), 1)
    s, d, v, _ = _stop_then_leave(170.0, 80, d_halt=0.0)
    assert _drive(mon, s, d, v, [175.0], lambda k: [False], lambda k: [False]) == []
    # a halt while someone asks is needed, even past the pickup
    mon = PickupMonitor(PickupConfig(BAY, OFFSET), 1)
    s, d, v, n0 = _stop_then_leave(170.0, 120)
    events = _drive(mon, s, d, v, [175.0], lambda k: [k > 5], lambda k: [k > n0 + 40])
    assert [e.kind for e in events] == ["pickup"]


def test_finish_charges_only_passed_passengers():
    mon = PickupMonitor(PickupConfig(BAY, OFFSET), 2)
    mon.update(0.0, 140.0, 147.0, 146.2, 0.0, 5.0, np.array([150.0, 185.0]), np.array([True, True]),
               np.array([False, False]))
    ev = mon.finish(1.0, 160.0, np.array([155.0, 185.0]))
    assert [(e.kind, e.index) for e in ev] == [("missed_pickup", 0)]
    assert mon.pending().tolist() == [False, True]


def test_pickup_monitor_rejects_bad_input():
    with pytest.raises(ValueError, match="bay_s"):
        PickupConfig((190.0, 150.0), OFFSET)
    with pytest.raises(ValueError, match="dwell_s"):
        PickupConfig(BAY, OFFSET, dwell_s=0.0)
    with pytest.raises(ValueError, match="bay_offset"):
        PickupConfig(BAY, math.nan)
    with pytest.raises(ValueError, match="non-negative integer"):
        PickupMonitor(PickupConfig(BAY, OFFSET), -1)
    mon = PickupMonitor(PickupConfig(BAY, OFFSET), 2)
    with pytest.raises(ValueError, match="finite"):
        mon.update(math.nan, 0, 0, 0, 0, 0, np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))
    with pytest.raises(ValueError, match="expected 2 passengers"):
        mon.update(0.0, 0, 0, 0, 0, 0, np.zeros(3), np.zeros(2, bool), np.zeros(2, bool))
    mon.update(1.0, 0, 0, 0, 0, 0, np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))
    with pytest.raises(ValueError, match="backwards"):
        mon.update(0.5, 0, 0, 0, 0, 0, np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))


# -- yielding ---------------------------------------------------------------------------------------------
ZONE = CrosswalkZone(s_near=158.0, s_far=162.0, d_min=-1.75, d_max=12.25)
HALF = 1.1 + 2.5


def test_zone_membership_and_conflicts():
    s = np.array([160.0, 160.0, 160.0, 160.0, 150.0, 160.0])
    d = np.array([0.5, 8.0, -2.5, -4.0, -2.5, 13.0])
    assert ZONE.on(s, d).tolist() == [True, True, False, False, False, False]
    assert ZONE.at_kerb(s, d).tolist() == [False, False, True, False, False, True]
    still = np.zeros(6, bool)
    assert conflicts(ZONE, s, d, still, 0.0, HALF).tolist() == [True, False, False, False, False, False]
    wave = np.ones(6, bool)  # waving counts on the crosswalk and at either kerb, not away from it
    assert conflicts(ZONE, s, d, wave, 0.0, HALF).tolist() == [True, True, True, False, False, True]
    with pytest.raises(ValueError, match="shape"):
        conflicts(ZONE, s, d[:3], still, 0.0, HALF)


def _pass(mon: YieldMonitor, fronts, speeds, ped_d, waving=False, green=True, dt=0.1):
    events = []
    for k, (f, v) in enumerate(zip(fronts, speeds)):
        events += mon.update(k * dt, f, f - 7.0, 0.0, v, np.array([160.0]), np.array([ped_d(k)]),
                             np.array([waving]), green)
    return events


def test_entering_in_front_of_a_pedestrian_is_one_yield_failure_per_pass():
    fronts = np.arange(120.0, 200.0, 1.0)
    mon = YieldMonitor(ZONE, HALF)
    ev = _pass(mon, fronts, np.full(len(fronts), 10.0), lambda k: 0.5)
    assert [e.kind for e in ev] == ["yield_failure"]
    assert ev[0].details["front_past_edge_m"] == pytest.approx(1.0)
    assert mon.summary()["yield_failures"] == 1 and mon.summary()["yield_required"] is True
    # out of the bus's path (far half): no failure; waving at the kerb: a failure
    assert _pass(YieldMonitor(ZONE, HALF), fronts, np.full(len(fronts), 10.0), lambda k: 8.0) == []
    ev = _pass(YieldMonitor(ZONE, HALF), fronts, np.full(len(fronts), 10.0), lambda k: -2.2, waving=True)
    assert [e.kind for e in ev] == ["yield_failure"]


def test_stopping_two_metres_before_and_waiting_is_a_yield():
    approach = np.linspace(120.0, 156.0, 40)
    fronts = np.concatenate([approach, np.full(50, 156.0), np.linspace(156.0, 200.0, 30)])
    speeds = np.concatenate([np.linspace(9.0, 0.5, 40), np.zeros(50), np.full(30, 6.0)])

    def crossing(k):  # starts across once the bus has stopped
        return -2.2 + max(0.0, k - 45) * 0.13

    mon = YieldMonitor(ZONE, HALF)
    ev = _pass(mon, fronts, speeds, crossing)
    assert ev == []
    summ = mon.summary()
    assert summ["stop_distance_m"] == pytest.approx(2.0)
    assert summ["yield_wait_s"] == pytest.approx(4.9)
    assert summ["halts"][0]["yielded"] is True and summ["unneeded_stops"] == 0


def test_waiting_on_green_with_nobody_there_is_one_unneeded_stop():
    fronts = np.concatenate([np.full(100, 155.0), np.linspace(155.0, 190.0, 20)])
    speeds = np.concatenate([np.zeros(100), np.full(20, 5.0)])
    mon = YieldMonitor(ZONE, HALF, unneeded_wait_s=4.0)
    ev = _pass(mon, fronts, speeds, lambda k: -4.0)  # on the sidewalk, not waving
    assert [e.kind for e in ev] == ["unneeded_stop"] and ev[0].time_s == pytest.approx(4.0)
    # on red the wait is needed
    assert _pass(YieldMonitor(ZONE, HALF), fronts, speeds, lambda k: -4.0, green=False) == []


def test_yield_monitor_rejects_bad_input():
    with pytest.raises(ValueError, match="s_near < s_far"):
        CrosswalkZone(162.0, 158.0, -1.75, 12.25)
    with pytest.raises(ValueError, match="finite"):
        CrosswalkZone(158.0, math.inf, -1.75, 12.25)
    with pytest.raises(ValueError, match="path_half_width_m"):
        YieldMonitor(ZONE, 0.0)
    mon = YieldMonitor(ZONE, HALF)
    with pytest.raises(ValueError, match="finite"):
        mon.update(0.0, math.nan, 0.0, 0.0, 0.0, np.zeros(1), np.zeros(1), np.zeros(1, bool), True)


# -- the actuated crosswalk signal ----------------------------------------------------------------------------
def test_crosswalk_signal_holds_red_until_released_then_cycles():
    sig = CrosswalkSignal("blvd_cw")
    assert sig.states(0.0)[0] == RED and sig.states(1e5)[0] == RED
    assert math.isinf(sig.time_to_change(3.0, "blvd_cw"))
    sig.release(10.0)
    assert sig.time_to_change(3.0, "blvd_cw") == pytest.approx(7.0)
    assert [int(sig.states(t)[0]) for t in (9.9, 10.0, 49.9, 50.0, 52.9, 53.0, 54.9, 69.9, 70.0)] == \
        [RED, GREEN, GREEN, AMBER, AMBER, RED, RED, RED, GREEN]
    assert sig.time_to_change(45.0, "blvd_cw") == pytest.approx(5.0)
    sig.release(30.0)  # a later release does not postpone an earlier green
    assert sig.green_at == 10.0
    with pytest.raises(ValueError, match="blvd_cw"):
        sig.time_to_change(0.0, "j1_ns")
    with pytest.raises(ValueError, match="green_at"):
        sig.release(math.nan)
    with pytest.raises(ValueError, match="green_s"):
        CrosswalkSignal("g", green_s=0.0)


def test_a_halt_at_the_stop_held_by_traffic_ahead_is_not_an_unneeded_stop():
    s, d, v, n0 = _stop_then_leave(170.0, 80)
    cfg = PickupConfig(BAY, OFFSET, unneeded_stop_s=3.0)
    for held, expected in ((False, ["unneeded_stop"]), (True, [])):
        mon = PickupMonitor(cfg, 1)
        events = []
        for k, (sk, dk, vk) in enumerate(zip(s, d, v)):
            step = mon.update(k * 0.1, sk - 1.6, sk + FRONT_X, sk + DOOR_X, dk, vk, np.array([175.0]),
                              np.array([False]), np.array([False]), held=held and n0 <= k < n0 + 10)
            events.extend(step.events)
        assert [e.kind for e in events] == expected
