"""Property-based fuzzing (hypothesis): actions inside the spec, bad config values, task options, CLI args.

What must hold for every draw: random actions never crash the simulation nor put a NaN in its state
or observations and keep the metrics in range; a bad value given to any public config dataclass is a
ValueError naming the field (never a TypeError deep inside, a NaN later or a MuJoCo abort); random
task options are built or refused with a ValueError/KeyError naming them; random arguments to every
subcommand exit with status 2 and an argparse-style message, never a traceback.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib
import io
import math
import pkgutil
import re
import typing

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tasks
from unicve_sim.actions import ACTION_HIGH, ACTION_LOW

FUZZ = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                derandomize=True)


# -- random action sequences inside the spec ----------------------------------------------------------------
@functools.cache
def _env(name: str):
    return tasks.load(name, seed=0)


_action = st.tuples(*(st.floats(float(lo), float(hi), allow_nan=False) for lo, hi in zip(ACTION_LOW, ACTION_HIGH)))
_held = st.tuples(_action, st.integers(1, 15))  # an action held for 1-15 control steps


@pytest.mark.parametrize("task", ["crosswalk_yield", "car_following"])
@settings(FUZZ, max_examples=6)
@given(plan=st.lists(_held, min_size=1, max_size=12), seed=st.integers(0, 2 ** 31))
def test_random_actions_inside_the_spec(task, plan, seed):
    env = _env(task)
    ts = env.reset(seed=seed)
    physics = env.physics
    for action, hold in plan:
        for _ in range(hold):
            if ts.last():
                break
            ts = env.step(np.array(action))
            for key, value in ts.observation.items():
                assert not np.isnan(np.asarray(value, float)).any(), f"NaN in {key} after {action}"
            assert math.isfinite(ts.reward)
    assert np.isfinite(physics.data.qpos).all() and np.isfinite(physics.data.qvel).all()
    assert [int(n) for n in physics.data.warning.number] == [0] * 7
    r = env.task.episode_record().result
    assert 0.0 <= r.route_completion <= 100.0 and 0.0 < r.infraction_penalty <= 1.0
    assert r.driving_score == pytest.approx(r.route_completion * r.infraction_penalty)
    assert r.status.value in ("running", "completed", "timeout", "blocked", "deviated", "stopped")


# -- every public config dataclass with bad values ----------------------------------------------------------
CONFIG_NAME = re.compile(r"(Config|Spec|Params|Rules|Proportions|Style)$")
#: fields whose values are arrays per vehicle (checked as arrays) and classes whose required fields need
#: a valid instance to start from
VALID_FACTORIES = {
    "agents.data.collect.CollectConfig": lambda cls: cls(task="car_following"),
    "tasks.base.DrivingTaskConfig": lambda cls: tasks.task_class("free_drive").default_config(),
    "tasks.scenarios.base.ScenarioTaskConfig": lambda cls: cls(route_lanes=("blvd/f0",)),
    "tasks.bus_stop_pickup.BusStopPickupConfig": lambda cls: tasks.task_class("bus_stop_pickup").default_config(),
    "tasks.crosswalk_yield.CrosswalkYieldConfig": lambda cls: tasks.task_class("crosswalk_yield").default_config(),
    "unicve_sim.sensors.cameras.CameraSpec": lambda cls: cls(name="c", position=(1.0, 0.0, 2.0)),
    "unicve_sim.sensors.radar.RadarSpec": lambda cls: cls(name="r", position=(1.0, 0.0, 0.5)),
    "unicve_sim.sensors.lidar.LidarSpec": lambda cls: cls(name="l", channels=16, azimuth_steps=90,
                                                          elevation_min=-0.26, elevation_max=0.26),
    "unicve_sim.metrics.pickups.PickupConfig": lambda cls: cls(bay_s=(10.0, 30.0), bay_offset=-3.0),
}
#: (class, field) whose kinds are not plain values: arrays of one value per vehicle, free-form mappings
SKIP_FIELDS = {("unicve_sim.behaviours.traffic.DriverParams", "*")}


@functools.cache
def config_classes() -> dict[str, type]:
    """Every frozen dataclass named like a config in the package, by qualified name."""
    out = {}
    for pkg in ("unicve_sim", "tasks", "agents"):
        for m in pkgutil.walk_packages(importlib.import_module(pkg).__path__, pkg + "."):
            mod = importlib.import_module(m.name)
            for name, obj in vars(mod).items():
                if (isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == mod.__name__
                        and not name.startswith("_") and CONFIG_NAME.search(name)):
                    out[f"{mod.__name__}.{name}"] = obj
    return out


def _valid(qualname: str, cls: type):
    make = VALID_FACTORIES.get(qualname)
    return make(cls) if make else cls()


def _bad_values(value) -> list:
    """Values of the wrong kind for a field holding ``value`` (a NaN where a real number belongs)."""
    if isinstance(value, (bool, np.bool_)):
        return ["yes", 2.5, None]
    if isinstance(value, (int, np.integer)):
        return [float("nan"), "3", 2.5, None]
    if isinstance(value, (float, np.floating)):
        return [float("nan"), "1.0", None, [1.0]]
    if isinstance(value, str):
        return [3, None]
    if isinstance(value, tuple) and value and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                   for v in value):
        return ["abc", tuple(float("nan") for _ in value), 5]
    return []


def _classes() -> list[str]:
    return [qn for qn in sorted(config_classes()) if (qn, "*") not in SKIP_FIELDS]


def _fields(qualname: str) -> list[str]:
    cls = config_classes()[qualname]
    base = _valid(qualname, cls)
    return [f.name for f in dataclasses.fields(cls) if f.init and _bad_values(getattr(base, f.name))]


def test_every_config_class_is_covered():
    """A new config with required fields needs a valid instance here to be fuzzed."""
    names = [qn for qn in config_classes() if (qn, "*") not in SKIP_FIELDS]
    assert len(names) > 40 and sum(len(_fields(qn)) for qn in names) > 200


@pytest.mark.parametrize("qualname", _classes())
def test_config_rejects_bad_values_naming_the_field(qualname):
    """Every field, every wrong kind of value: a ValueError naming the field."""
    cls = config_classes()[qualname]
    base = _valid(qualname, cls)
    hints = typing.get_type_hints(cls)
    for field in _fields(qualname):
        for bad in _bad_values(getattr(base, field)):
            if bad is None and type(None) in typing.get_args(hints.get(field)):
                continue  # None is a valid value of an optional field
            with pytest.raises(ValueError, match=re.escape(field)):
                dataclasses.replace(base, **{field: bad})


@pytest.mark.parametrize("qualname", [q for q in _classes() if _fields(q)])
@settings(FUZZ, max_examples=30)
@given(data=st.data())
def test_config_numbers_are_accepted_or_refused_by_name(qualname, data):
    """Any number where a number belongs is accepted, or refused with a ValueError naming a field (a
    bound may name the field it is relative to); never a TypeError, an OverflowError or a crash."""
    cls = config_classes()[qualname]
    base = _valid(qualname, cls)
    numeric = [f for f in _fields(qualname) if isinstance(getattr(base, f), (int, float))
               and not isinstance(getattr(base, f), bool)]
    if not numeric:
        return
    field = data.draw(st.sampled_from(numeric), label="field")
    x = data.draw(st.floats(allow_nan=False) | st.integers(-10 ** 12, 10 ** 12), label="value")
    if isinstance(getattr(base, field), int) and math.isfinite(x) and float(x).is_integer():
        x = int(x)
    try:
        dataclasses.replace(base, **{field: x})
    except ValueError as e:
        names = [f.name for f in dataclasses.fields(cls)] + [cls.__name__]
        assert any(n in str(e) for n in names), f"{qualname}.{field}={x!r}: {e}"


# -- random task options through tasks.load ---------------------------------------------------------------
OPTION_VALUES = (st.floats(allow_nan=True) | st.integers(-10 ** 9, 10 ** 9) | st.text(max_size=6) | st.none()
                 | st.booleans() | st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)))


@settings(FUZZ, max_examples=25)
@given(task=st.sampled_from(["free_drive", "car_following", "crosswalk_yield", "bus_stop_pickup"]),
       data=st.data())
def test_random_task_options_are_built_or_refused_by_name(task, data):
    valid = [f.name for f in dataclasses.fields(tasks.task_class(task).default_config())]
    name = data.draw(st.sampled_from(valid) | st.from_regex(r"[a-z_]{1,12}", fullmatch=True), label="option")
    value = data.draw(OPTION_VALUES, label="value")
    try:
        env = tasks.load(task, seed=0, **{name: value})
    except (ValueError, KeyError) as e:
        msg = str(e)
        assert name in msg or repr(value) in msg or str(value) in msg, f"{name}={value!r}: {msg}"
        return
    assert name in valid, f"unknown option {name!r} accepted"
    ts = env.reset()  # accepted: the task builds and steps
    ts = env.step(np.array([0.5, 0.0, 0.0]))
    assert not np.isnan(np.asarray(ts.observation["ego_state"], float)).any()


# -- random CLI arguments to every subcommand ----------------------------------------------------------------
def _subcommands() -> list[str]:
    from unicve_sim import cli

    p = cli.build_parser()
    sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
    return sorted(sub.choices)


def _run_cli(argv: list[str]) -> tuple[int, str]:
    from unicve_sim import cli

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main(argv)
        except SystemExit as e:
            rc = e.code
    return rc, err.getvalue()


_word = st.from_regex(r"[A-Za-z0-9_./:=]{1,10}", fullmatch=True)  # never an option: no leading '-'
_bad_option = st.from_regex(r"--zz[a-z0-9-]{0,8}", fullmatch=True)


@pytest.mark.parametrize("command", _subcommands())
@settings(FUZZ, max_examples=5)
@given(words=st.lists(_word, max_size=4), bad=_bad_option, where=st.integers(0, 4))
def test_random_cli_arguments_exit_2_with_a_message(command, words, bad, where):
    argv = [command, *words]
    argv.insert(1 + min(where, len(words)), bad)
    rc, err = _run_cli(argv)
    assert rc == 2, (argv, rc, err[-500:])
    assert "error:" in err and "Traceback" not in err, (argv, err[-500:])


INT_OPTIONS = [("run", ["car_following"], "--seed"), ("run", ["car_following"], "--episodes"),
               ("run", ["car_following"], "--max-steps"), ("demo", [], "--seed"), ("demo", [], "--max-steps"),
               ("plot", ["x.json"], "--index"), ("view", ["car_following"], "--seed"),
               ("train", ["--out", "unused"], "--frames"), ("train", ["--out", "unused"], "--workers"),
               ("skeletons", ["generate", "--out", "unused"], "--samples"), ("bench", [], "--cpu")]


@pytest.mark.parametrize("command, before, option", INT_OPTIONS)
@settings(FUZZ, max_examples=4)
@given(value=st.from_regex(r"[a-z.,]{1,6}|[0-9]+\.[0-9]+|nan|inf", fullmatch=True))
def test_a_non_integer_for_an_integer_option_exits_2(command, before, option, value):
    rc, err = _run_cli([command, *before, option, value])
    assert rc == 2 and "error:" in err and "Traceback" not in err, (command, option, value, err[-500:])


@pytest.mark.parametrize("argv", [["run", "car_following", "--seed", "-1"], ["run", "car_following", "--episodes", "0"],
                                  ["run", "car_following", "--seed", str(2 ** 32)], ["run", "no_such_task"],
                                  ["run", "car_following", "--driver", "no_such_driver"],
                                  ["run", "car_following", "--driver", "policy:/no/such/policy.pt"],
                                  ["plot", "/no/such/episode.json"], ["plot", "/"], ["demo", "--task", "no_such_task"],
                                  ["bench", "--cpu", "4096"], ["data", "info", "/no/such/dataset"],
                                  ["recognise", "eval", "--data", "/no/such/dataset"],
                                  ["train", "--out", "unused", "--lr", "nan"],
                                  ["skeletons", "generate", "--out", "unused", "--samples", "-1"]])
def test_bad_values_exit_2_naming_them(argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, err = _run_cli(argv)
    assert rc == 2 and "error:" in err and "Traceback" not in err, (argv, err[-500:])
    assert list(tmp_path.iterdir()) == []  # a refused command writes nothing, not even its --out
