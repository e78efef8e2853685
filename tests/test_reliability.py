"""Reliability: a short soak, physics abuse, a training run killed with SIGKILL and resumed.

The abuse cases drive the bus the way no driver should (full lock at top speed, full throttle into a
building, 12 m/s into a pedestrian, brake and steer flipped every control step) and check that the
physics stays sane (no MuJoCo warning, no NaN, no launch into the sky, no speed above the governor's)
and that the episode ends with the status and infractions the rules give. Full-size soak:
``python -m bench.soak`` (docs/reliability.md).
"""

from __future__ import annotations

import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import tasks
from bench import soak
from tasks.scenarios.base import Scenario, ScenarioTask, ScenarioTaskConfig
from unicve_sim.behaviours.motions import Behaviour, Motion, MotionParams
from unicve_sim.env import DrivingEnvironment
from unicve_sim.metrics import InfractionType as I
from unicve_sim.metrics.route_monitor import EndingRules

ROOT = Path(__file__).resolve().parents[1]
#: short ending rules so an abused bus that comes to rest ends its episode in seconds
QUICK_END = EndingRules(blocked_time_s=5.0, timeout_s_per_m=0.05)
TOP_SPEED = 12.0  # the governor's


# -- soak -------------------------------------------------------------------------------------------------
def test_short_soak_passes_every_check(tmp_path):
    """24 episodes in one process (23 short, 1 of bus_route), 30 steps each: every episode checked (each
    short task and driver 3-4 times; `python -m bench.soak` runs the long one)."""
    out = tmp_path / "soak.json"
    log = tmp_path / "soak.jsonl"
    rc = soak.main(["--episodes", "23", "--route-episodes", "1", "--max-steps", "30", "--warmup", "8",
                    "--json", str(out), "--log", str(log), "--quiet"])
    res = json.loads(out.read_text())
    assert res["failures"] == [] and rc == 0, res["failures"][:3]
    assert res["episodes"] == 24 and res["complete"]
    assert len(log.read_text().splitlines()) == 24
    assert res["nan_observations"] == 0 and res["mujoco_warnings"] == {} and res["errors"] == 0
    assert res["rss_kb"]["growth"] <= 0.05
    assert {k.split("/")[0] for k in res["by_task_driver"]} == {*soak.SHORT_TASKS, soak.ROUTE_TASK}
    assert {k.split("/")[1] for k in res["by_task_driver"]} == set(soak.DRIVERS)
    again = soak.summarize_log(str(log), 8, 0.05)  # a killed soak is summarised from its log alone
    assert again["episodes"] == 24 and again["rss_kb"] == res["rss_kb"] and again["failed_episodes"] == 0


def test_soak_checks_catch_what_they_look_for():
    class TS:
        def __init__(self, obs, reward=0.0):
            self.observation, self.reward = obs, reward

    c = soak.StepChecks()
    c.check(TS({"a": np.zeros(3, np.float32), "n": np.arange(3)}))
    assert (c.nan_obs, c.inf_obs, c.bad_reward) == (0, 0, 0)
    c.check(TS({"a": np.array([0.0, np.nan])}))
    c.check(TS({"a": np.array([np.inf])}, reward=float("nan")))
    assert (c.nan_obs, c.inf_obs, c.bad_reward) == (1, 1, 1) and "NaN in a at step 2" == c.first_bad

    from unicve_sim.metrics.driving_score import RouteResult

    good = RouteResult.build(80.0, {I.COLLISION_VEHICLE: 1}, route_length_m=100.0, duration_s=10.0,
                             status="completed")
    assert soak.metric_problems(good) == []
    running = RouteResult.build(80.0, {}, route_length_m=100.0, duration_s=10.0, status="running")
    assert soak.metric_problems(running) == ["status 'running'"]
    sched = soak.schedule(9, 3)
    assert [t for t, _ in sched].count("bus_route") == 3 and sched[0][0] == "bus_route"
    with pytest.raises(ValueError, match="not both 0"):
        soak.schedule(0, 0)


def test_soak_cli_rejects_bad_arguments(capsys):
    for argv, msg in ((["--episodes", "-1"], "--episodes must be >= 0"), (["--tasks", "nope"], "unknown task"),
                      (["--drivers", "nope"], "unknown driver"), (["--max-rss-growth", "nan"], "max-rss-growth"),
                      (["--episodes", "0", "--route-episodes", "0"], "nothing to run")):
        with pytest.raises(SystemExit) as e:
            soak.main(argv)
        assert e.value.code == 2 and msg in capsys.readouterr().err


# -- physics abuse ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def free_drive():
    return tasks.load("free_drive", seed=0, ending=QUICK_END)


def drive(env, policy, seed: int = 0, max_steps: int = 3000) -> dict:
    """Run ``policy(step, world)`` to the episode's end; what a sane simulation must keep bounded."""
    ts = env.reset(seed=seed)
    task, physics = env.task, env.physics
    chassis = task.bus._handles(physics).chassis
    out = {"nan": 0, "v_max": 0.0, "z_max": 0.0, "roll_max": 0.0, "d_max": 0.0, "steps": 0}
    while not ts.last() and out["steps"] < max_steps:
        ts = env.step(policy(out["steps"], task.world))
        out["steps"] += 1
        w = task.world
        out["nan"] += sum(int(np.isnan(np.asarray(v, float)).any()) for v in ts.observation.values())
        out["v_max"] = max(out["v_max"], float(np.hypot(*w.ego_velocity[:2])))
        out["z_max"] = max(out["z_max"], float(physics.data.xpos[chassis][2]))
        out["roll_max"] = max(out["roll_max"], float(np.abs(task.bus.roll_pitch(physics)).max()))
        out["d_max"] = max(out["d_max"], abs(w.route_d))
    assert ts.last(), f"episode did not end in {max_steps} steps"
    r = task.episode_record().result
    out.update(status=r.status.value, rc=r.route_completion, ds=r.driving_score, penalty=r.infraction_penalty,
               infractions={t: n for t, n in r.infractions.items() if n},
               warnings=[int(n) for n in physics.data.warning.number],
               finite=bool(np.isfinite(physics.data.qpos).all() and np.isfinite(physics.data.qvel).all()))
    return out


def assert_sane(o: dict) -> None:
    assert o["nan"] == 0 and o["finite"]
    assert o["warnings"] == [0] * len(o["warnings"])  # no qacc, qpos, qvel, contact or constraint warnings
    assert o["v_max"] <= TOP_SPEED + 0.5  # no energy from nowhere
    assert o["z_max"] < 3.0  # the chassis origin (rear axle) never flies above the bus's own height
    assert math.isclose(o["ds"], o["rc"] * o["penalty"], rel_tol=1e-9, abs_tol=1e-9)


def test_full_lock_at_top_speed(free_drive):
    """Up to the governor's speed, then the wheel to full lock, throttle held: the bus spins off the road."""
    for lock in (1.0, -1.0):
        state = {"locked": False}

        def policy(k, w, lock=lock, state=state):
            state["locked"] |= w.ego_speed >= TOP_SPEED - 0.2
            return np.array([1.0, 0.0, lock if state["locked"] else 0.0])

        o = drive(free_drive, policy)
        assert_sane(o)
        assert o["v_max"] >= TOP_SPEED - 0.3 and o["d_max"] > 3.0  # it was at top speed and left its lane
        assert o["status"] in ("blocked", "deviated") and o["rc"] < 10.0
        event = I.VEHICLE_BLOCKED if o["status"] == "blocked" else I.ROUTE_DEVIATION
        assert o["infractions"].get(event) == 1
        assert not {I.COLLISION_PEDESTRIAN, I.COLLISION_VEHICLE} & set(o["infractions"])  # an empty town


def test_full_throttle_into_a_building(free_drive):
    """Aimed at the nearest building from the start, throttle held: one static collision, blocked, and the
    bus stays outside the walls (no tunnelling)."""
    env = free_drive
    ts = env.reset(seed=0)
    task, physics = env.task, env.physics
    x, y, _ = task.bus.pose(physics)
    b = min(task.network.buildings, key=lambda b: math.hypot(b.centre[0] - x, b.centre[1] - y))
    task.bus.set_pose(physics, float(x), float(y), math.atan2(b.centre[1] - y, b.centre[0] - x), 0.0)
    physics.forward()
    c, s = math.cos(b.yaw), math.sin(b.yaw)
    inside = []
    v_max, steps = 0.0, 0
    while not ts.last() and steps < 2000:
        ts = env.step(np.array([1.0, 0.0, 0.0]))
        steps += 1
        v_max = max(v_max, task.world.ego_speed)
        for g in task.bus.geom_ids(physics):  # every collision geom's centre stays outside the footprint
            px, py = physics.data.geom_xpos[g][:2] - np.asarray(b.centre)
            u, v = c * px + s * py, -s * px + c * py
            inside.append(abs(u) < b.size[0] / 2 - 0.3 and abs(v) < b.size[1] / 2 - 0.3)
        assert not np.isnan(np.asarray(ts.observation["ego_state"])).any()
    r = task.episode_record().result
    counts = {t: n for t, n in r.infractions.items() if n}
    assert ts.last() and r.status.value == "blocked"
    assert counts.get(I.COLLISION_STATIC) == 1 and counts.get(I.VEHICLE_BLOCKED) == 1
    assert v_max > 3.0 and not any(inside)
    assert [int(n) for n in physics.data.warning.number] == [0] * 7


class _PedestrianInLane(Scenario):
    """One pedestrian standing across the kerb lane at the span's start."""

    name = "pedestrian_in_lane"
    n_pedestrians = 1

    def initialize(self, task, physics, rng):
        p = self.peds[0]
        p.set_motion(Motion(Behaviour.STAND, MotionParams(seed=0), p.style), 0.0, blend=0.0)
        x, y, yaw = task.route.pose_at(self.s_start)
        p.place(physics, (float(x), float(y)), float(yaw) + math.pi / 2)


class _PedestrianTask(ScenarioTask):
    name = "pedestrian_in_lane"

    @classmethod
    def default_config(cls, **options):
        return ScenarioTaskConfig(**{"route_lanes": ("blvd/f0",), "start_s": 40.0, "end_s": 200.0,
                                     "initial_speed": TOP_SPEED, **options})

    def make_scenarios(self):
        return [_PedestrianInLane(110.0, 130.0)]


def test_bus_into_a_pedestrian_at_top_speed():
    """Lane kept, throttle held at 12 m/s into a standing pedestrian: one pedestrian collision, a ragdoll,
    the route completed (LB1.0 drives on) with DS = RC x 0.5."""
    env = DrivingEnvironment(_PedestrianTask(_PedestrianTask.default_config()), random_state=0,
                             strip_singleton_obs_buffer_dim=True, raise_exception_on_physics_error=True)
    hit = {}

    def policy(k, w):
        ped = env.task.pedestrians[0]
        if "v" not in hit and ped.is_ragdoll(env.physics):
            hit["v"] = w.ego_speed
        return np.array([1.0, 0.0, float(np.clip(-0.3 * w.route_d - 1.5 * w.heading_error, -1.0, 1.0))])

    o = drive(env, policy)
    assert_sane(o)
    assert hit.get("v", 0.0) >= 11.0  # struck at (nearly) top speed
    assert o["status"] == "completed" and o["infractions"] == {I.COLLISION_PEDESTRIAN: 1}
    assert o["penalty"] == 0.5 and o["ds"] == pytest.approx(0.5 * o["rc"])


def test_brake_and_steer_flipped_every_control_step(free_drive):
    """At top speed, brake held and the wheel flipped lock to lock at every 10 Hz step: the bus stops in
    its lane, upright, and the episode ends blocked with nothing hit."""
    state = {"braking": False}

    def policy(k, w):
        state["braking"] |= w.ego_speed >= TOP_SPEED - 0.2
        if not state["braking"]:
            return np.array([1.0, 0.0, 0.0])
        return np.array([0.0, 1.0, 1.0 if k % 2 else -1.0])

    o = drive(free_drive, policy)
    assert_sane(o)
    assert o["status"] == "blocked" and o["infractions"] == {I.VEHICLE_BLOCKED: 1}
    assert o["d_max"] < 1.5 and o["roll_max"] < math.radians(5.0)
    # throttle and brake swapped with the steer at every step: bounded, whatever it hits
    o = drive(free_drive, lambda k, w: np.array([1.0, 0.0, 1.0]) if k % 2 else np.array([0.0, 1.0, -1.0]),
              max_steps=3000)
    assert_sane(o)
    assert o["status"] in ("blocked", "deviated", "timeout")


# -- a training run killed with SIGKILL -------------------------------------------------------------------
TRAIN_ARGS = ["--algo", "sac", "--task", "car_following", "--frames", "240", "--frames-per-batch", "30",
              "--init-random-frames", "30", "--batch-size", "16", "--updates-per-frame", "0.25",
              "--eval-every", "1000000", "--checkpoint-every", "60", "--max-episode-steps", "30", "--no-progress"]


def _train_cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "agents.scripts.train", *TRAIN_ARGS, "--out", str(out), *extra]


def _logged_frames(out: Path) -> int:
    f = out / "log" / "scalars" / "train" / "reward_per_frame.csv"
    lines = f.read_text().splitlines() if f.exists() else []
    return max((int(line.split(",")[0]) for line in lines if line.count(",") == 1), default=0)


def test_training_killed_at_a_random_moment_resumes_from_its_last_checkpoint(tmp_path):
    from agents.scripts.utils import load_checkpoint

    out = tmp_path / "run"
    work = tmp_path / "work"  # the working directory: nothing may be written there (only into --out)
    work.mkdir()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(_train_cmd(out), cwd=work, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "checkpoint.pt").exists():
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "no checkpoint within 120 s"
            time.sleep(0.05)
        time.sleep(random.Random(18).uniform(0.0, 1.0))  # a random moment after the first checkpoint
        os.killpg(proc.pid, signal.SIGKILL)
        assert proc.wait(30) == -signal.SIGKILL, "the run finished before it could be killed"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    reached = _logged_frames(out)
    ck = load_checkpoint(out / "checkpoint.pt")  # never half-written: loads, weights only
    assert ck["kind"] == "unicve-sim checkpoint" and 60 <= ck["frames"] <= reached
    assert reached - ck["frames"] <= 60 + 30  # at most one checkpoint interval (and the batch in flight)
    res = subprocess.run(_train_cmd(out, "--resume"), check=False, cwd=work, env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    result = json.loads((out / "result.json").read_text())
    assert result["frames"] == 240 and result["updates"] >= ck["updates"]
    final = load_checkpoint(out / "checkpoint.pt")
    assert final["frames"] == 240
    # the killed run's checkpoint named a buffer of its own step; only the final one is left
    assert ck["buffer"]["frames"] == ck["frames"] and ck["buffer"]["len"] == ck["frames"]
    assert [d.name for d in out.glob("*buffer_saved*")] == [final["buffer"]["dir"]]
    assert list(work.iterdir()) == []


_WRITER = """
import sys, torch
from pathlib import Path
from agents.scripts.utils import save_checkpoint
p = Path(sys.argv[1]); k = 0
while True:
    k += 1
    save_checkpoint(p, {"k": k, "w": torch.full((2_000_000,), float(k))})
    print(k, flush=True)
"""


def test_a_checkpoint_killed_mid_write_is_the_old_or_the_new_one(tmp_path):
    """SIGKILL a process that rewrites an 8 MB checkpoint in a loop, at random moments: the file on disk
    always loads whole, and holds one complete version."""
    from agents.scripts.utils import load_checkpoint

    rng = random.Random(7)
    path = tmp_path / "ck.pt"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    for _ in range(2):
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], cwd=ROOT, env=env,
                                stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip()  # at least one version written
            time.sleep(rng.uniform(0.0, 0.5))
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        ck = load_checkpoint(path)
        assert ck["w"].shape == (2_000_000,) and bool((ck["w"] == float(ck["k"])).all())


# -- the replay buffer and the checkpoint: saved as a pair -----------------------------------------------------
class _Killed(BaseException):
    """Stands for a SIGKILL at one point of ``Trainer.save`` (nothing after it runs)."""


def _trainer(out: Path):
    from agents.rl.modules import NetworkConfig
    from agents.scripts.config import TrainConfig
    from agents.scripts.train import Trainer

    cfg = TrainConfig(algo="sac", task="car_following", frames=240, buffer_size=500, seed=3,
                      network=NetworkConfig(hidden=16, actor_feat=8))
    return Trainer(cfg, out, progress=False)


def _collect(tr, n: int) -> None:
    """``n`` frames into the buffer as the collector would add them (their values count up) and 5 updates."""
    import torch
    from tensordict import TensorDict

    tr.rb.extend(TensorDict({"x": torch.arange(tr.frames, tr.frames + n, dtype=torch.float32)}, [n]))
    tr.frames += n
    tr.updates += 5


def _kill_at(monkeypatch, name: str) -> None:
    import agents.scripts.train as train_mod

    real = train_mod.save_checkpoint

    def save_checkpoint(path, payload):
        if Path(path).name == name:
            raise _Killed(name)
        real(path, payload)

    monkeypatch.setattr(train_mod, "save_checkpoint", save_checkpoint)


def _buffers(out: Path) -> list[str]:
    return sorted(d.name for d in out.iterdir() if "buffer_saved" in d.name)


def test_a_save_killed_between_the_buffer_and_the_checkpoint_resumes_with_the_matching_pair(tmp_path, monkeypatch):
    import torch

    from agents.scripts.train import BUFFER_TAG

    out = tmp_path / "run"
    tr = _trainer(out)
    _collect(tr, 60)
    tr.save()
    first = _buffers(out)
    assert first == ["buffer_saved_0000000060_0000000005"]
    # killed after the new buffer, before the checkpoint: resume takes the old checkpoint and its own buffer
    _collect(tr, 60)
    _kill_at(monkeypatch, "checkpoint.pt")
    with pytest.raises(_Killed):
        tr.save()
    monkeypatch.undo()
    assert _buffers(out) == first + ["buffer_saved_0000000120_0000000010"]
    tr = _trainer(out)
    tr.restore()
    assert (tr.frames, tr.updates, len(tr.rb)) == (60, 5, 60)
    assert torch.equal(tr.rb[:60]["x"], torch.arange(60.0))
    assert _buffers(out) == first  # the orphan is gone
    # killed after the checkpoint, before the policy and the clean-up: resume takes the new pair
    _collect(tr, 90)
    _kill_at(monkeypatch, "policy.pt")
    with pytest.raises(_Killed):
        tr.save()
    monkeypatch.undo()
    tr = _trainer(out)
    tr.restore()
    assert (tr.frames, tr.updates, len(tr.rb)) == (150, 10, 150)
    assert torch.equal(tr.rb[:150]["x"], torch.arange(150.0))
    assert _buffers(out) == ["buffer_saved_0000000150_0000000010"]
    # a save at an unchanged step (the run's final one) keeps the buffer it already wrote
    tr.save()
    assert _buffers(out) == ["buffer_saved_0000000150_0000000010"]
    # a buffer from another step, or none at all: resume refuses, naming the directory
    d = out / "buffer_saved_0000000150_0000000010"
    tag = json.loads((d / BUFFER_TAG).read_text())
    (d / BUFFER_TAG).write_text(json.dumps({**tag, "frames": 90}))
    with pytest.raises(ValueError, match=f"replay buffer {d} is from .*'frames': 90"):
        _trainer(out).restore()
    (d / BUFFER_TAG).write_text(json.dumps(tag))
    (d / "storage" / "x.memmap").write_bytes(b"\0" * 8)  # torch would zero-fill it back to length on load
    with pytest.raises(ValueError, match=f"replay buffer file {d / 'storage' / 'x.memmap'} is 8 bytes, written as"):
        _trainer(out).restore()
    (d / BUFFER_TAG).write_text(json.dumps(tag))
    (d / "storage" / "x.memmap").write_bytes(b"\0" * tag["files"]["storage/x.memmap"])
    (d / "prefetch.pkl").write_bytes(b"\x80\x04N.")
    with pytest.raises(ValueError, match=r"holds pickled files \['prefetch.pkl'\]: refused"):
        _trainer(out).restore()
    (d / "prefetch.pkl").unlink()
    (d / "storage" / "meta.json").write_text("{")
    (d / BUFFER_TAG).write_text(json.dumps({**tag, "files": {}}))
    with pytest.raises(ValueError, match=f"cannot read replay buffer {d}: truncated or corrupt"):
        _trainer(out).restore()
    shutil.rmtree(d)
    with pytest.raises(ValueError, match=f"names the replay buffer {d}, which is missing"):
        _trainer(out).restore()


def test_a_checkpoint_from_before_buffer_tags_resumes_with_a_warning(tmp_path, capsys):
    """An earlier version wrote one untagged ``buffer_saved/`` and a checkpoint without a buffer record: it is
    loaded when its length fits the checkpoint, refused when it does not."""
    from agents.scripts.utils import load_checkpoint, save_checkpoint

    out = tmp_path / "run"
    tr = _trainer(out)
    _collect(tr, 60)
    tr.save()
    ck = load_checkpoint(out / "checkpoint.pt")
    (out / ck.pop("buffer")["dir"]).rename(out / "buffer_saved")
    save_checkpoint(out / "checkpoint.pt", ck)
    tr = _trainer(out)
    tr.restore()
    assert len(tr.rb) == 60 and "predates replay-buffer tags" in capsys.readouterr().err
    save_checkpoint(out / "checkpoint.pt", {**ck, "frames": 90})
    with pytest.raises(ValueError, match="holds 60 frames, but the checkpoint .* at 90 frames needs 90"):
        _trainer(out).restore()
