"""DAgger: collection with another executor (expert labels), bad settings, and a tiny loop end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import tasks
from agents.data.collect import CollectConfig, collect
from agents.drivers import make_driver
from tasks.free_drive import FreeDrive


class ShortDrive(FreeDrive):
    """40 m of the empty route: a fast environment, and validation and test episodes (never truncated)
    that end within seconds."""

    name = "dagger_short_drive"

    @classmethod
    def default_config(cls, **options):
        return super().default_config(**{"end_s": 45.0, **options})


tasks.register(ShortDrive.name, __name__, "ShortDrive")
FULL = np.array([1.0, 0.0, 0.0], np.float32)  # full_throttle's action


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def test_executor_acts_expert_labels():
    cfg = CollectConfig(ShortDrive.name, episodes=1, seed=3, max_steps=30, executor="full_throttle", reward=False)
    td, _, m = collect(cfg, progress=False)
    assert torch.equal(td["action"], torch.as_tensor(FULL).expand(30, 3))  # the executor's action ran
    assert not torch.allclose(td["expert_action"], td["action"])  # the expert's labels are its own
    assert m["executor"] == {"spec": "full_throttle"} and m["expert_prob"] == 0.0
    assert m["per_episode"][0]["executor_steps"] == 30

    td1, _, m1 = collect(CollectConfig(ShortDrive.name, episodes=1, seed=3, max_steps=30, executor="full_throttle",
                                       expert_prob=1.0, reward=False), progress=False)
    assert torch.equal(td1["action"], td1["expert_action"]) and m1["per_episode"][0]["executor_steps"] == 0


def test_expert_prob_mixes_per_chunk_and_is_seeded(tmp_path):
    cfg = CollectConfig(ShortDrive.name, episodes=1, seed=4, max_steps=40, executor="full_throttle",
                        expert_prob=0.5, noise_hold=5, reward=False)
    a, _, m = collect(cfg, tmp_path / "a", progress=False)
    collect(cfg, tmp_path / "b", progress=False)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    for f in files:  # same seed, same bytes
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    own = (a["action"] == torch.as_tensor(FULL)).all(-1)
    expert = (a["action"] == a["expert_action"]).all(-1)
    assert bool((own | expert).all())
    chunks = own.reshape(8, 5)
    assert bool((chunks == chunks[:, :1]).all())  # one draw per noise_hold chunk
    assert 0 < int(chunks[:, 0].sum()) < 8 and m["per_episode"][0]["executor_steps"] == int(own.sum())


def test_policy_executor_is_recorded_with_its_hash(tmp_path):
    import shutil

    policy = tmp_path / "p.pt"
    shutil.copy("assets/policies/bc_bus_route.pt", policy)
    td, _, m = collect(CollectConfig(ShortDrive.name, episodes=1, seed=5, max_steps=5, executor=f"policy:{policy}",
                                     reward=False), progress=False)
    assert m["executor"]["spec"] == f"policy:{policy}" and len(m["executor"]["sha256"]) == 64
    assert not torch.equal(td["action"], td["expert_action"])


@pytest.mark.parametrize("kwargs, name", [
    ({"executor": "no_such_driver"}, "executor"),
    ({"executor": "policy:/nonexistent/policy.pt"}, "executor"),
    ({"executor": "full_throttle", "expert_prob": -0.1}, "expert_prob"),
    ({"executor": "full_throttle", "expert_prob": 1.5}, "expert_prob"),
    ({"executor": "full_throttle", "expert_prob": float("nan")}, "expert_prob"),
    ({"executor": "full_throttle", "expert_prob": "0.5"}, "expert_prob"),
    ({"expert_prob": 0.5}, "expert_prob"),  # without an executor the expert always drives
    ({"executor": 3}, "executor"),
])
def test_bad_executor_settings_name_themselves(kwargs, name):
    with pytest.raises(ValueError, match=name):
        CollectConfig(ShortDrive.name, **kwargs)


def test_cli_exposes_executor(tmp_path, capsys):
    from agents.data.cli import main

    out = tmp_path / "d"
    assert main(["collect", "--task", ShortDrive.name, "--max-steps", "5", "--out", str(out), "--no-progress",
                 "--executor", "full_throttle", "--expert-prob", "0.25", "--no-reward"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["executor"] == {"spec": "full_throttle"} and m["expert_prob"] == 0.25
    assert json.loads(capsys.readouterr().out)["executor"] == "full_throttle"


@pytest.mark.parametrize("kwargs, name", [({"beta0": 1.5}, "beta0"), ({"beta_decay": -1.0}, "beta_decay"),
                                          ({"iterations": -1}, "iterations"), ({"val_episodes": 6}, "val_episodes"),
                                          ({"task": "no_such_task"}, "no_such_task"), ({"seeds": 0}, "seeds"),
                                          ({"intention_obs": "psychic"}, "psychic"), ({"stall_s": -1.0}, "stall_s"),
                                          ({"teacher": "oracle"}, "oracle"), ({"test_pick": "luckiest"}, "luckiest")])
def test_bad_dagger_config_names_the_value(kwargs, name):
    from agents.scripts.dagger import DaggerConfig

    with pytest.raises(ValueError, match=name):
        DaggerConfig(**kwargs)


def test_tiny_dagger_runs_end_to_end_and_resumes(tmp_path, monkeypatch):
    from agents.scripts import dagger, learning_experiments
    from agents.scripts.config import TEST_SEED_BASE, VALIDATION_SEEDS

    out, docs = tmp_path / "out", tmp_path / "docs"
    argv = ["--task", ShortDrive.name, "--out", str(out), "--docs", str(docs), "--iterations", "1",
            "--episodes-per-iter", "1", "--expert-episodes", "1", "--bc-steps", "150", "--val-episodes", "1",
            "--test-episodes", "1", "--max-episode-steps", "60", "--intention-obs", "ground_truth"]
    assert dagger.main(argv) == 0
    res = json.loads((docs / "results.json").read_text())
    assert (docs / "results.md").read_text().startswith(f"# DAgger on `{ShortDrive.name}`")
    assert (docs / "learning_curves.png").stat().st_size > 0
    assert (out / "dagger_config.json").exists() and (out / "results.json").exists()
    rows = res["curves"][0]
    assert [r["iteration"] for r in rows] == [0, 1] and rows[1]["beta"] == 0.5
    expert = json.loads((out / "data" / f"{ShortDrive.name}-noisy" / "manifest.json").read_text())  # 1 episode
    dag = json.loads((out / "seed0" / "iter1" / "data" / "manifest.json").read_text())
    assert dag["executor"]["spec"] == f"policy:{out / 'seed0' / 'iter0' / 'bc' / 'policy.pt'}"
    assert dag["expert_prob"] == 0.5 and dag["episode_seeds"] == [dagger.DAGGER_SEED]
    assert expert["intention"] == dag["intention"] == "ground_truth" and dag["stall_s"] == 30.0
    clone = out / "seed0" / "iter0" / "bc" / "policy.pt"
    # the recorder hands its intention estimate to the executor: the same actions as the executor's own
    shared, _, _ = collect(CollectConfig(ShortDrive.name, episodes=1, seed=9, max_steps=20, executor=f"policy:{clone}",
                                         intention="ground_truth", reward=False), progress=False)
    own, _, _ = collect(CollectConfig(ShortDrive.name, episodes=1, seed=9, max_steps=20, executor=f"policy:{clone}",
                                      reward=False), progress=False)
    assert torch.equal(shared["action"], own["action"])
    # a policy trained on the ground truth, driven with what the recogniser sees
    assert make_driver(f"policy+recognised_latched:{clone}").intention_obs == "recognised_latched"
    assert make_driver(f"policy:{clone}").intention_obs == "ground_truth"
    # charged: every recorded frame so far; trained on: the completed expert episodes + every DAgger frame
    assert rows[0]["frames"] == expert["transitions"] == res["expert_frames"]
    assert rows[1]["frames"] == rows[0]["frames"] + dag["transitions"]
    assert rows[1]["trained_frames"] == res["expert_frames_cloned"] + dag["transitions"]
    assert res["validation_seeds"] == [VALIDATION_SEEDS[0]] and res["test_seeds"] == [TEST_SEED_BASE]
    assert res["summary"][0]["algo"] == "dagger" and res["summary"][0]["iteration"] == 1
    assert "| dagger (iteration 1" in (docs / "results.md").read_text()

    # the same aggregate, another network: iteration 1's data retrained with the intention gate
    from agents.scripts import dagger_retrain

    assert dagger_retrain.main(["--run", str(out), "--iteration", "1", "--out", str(tmp_path / "gate"),
                                "--intent-summary"]) == 0
    gate = json.loads((tmp_path / "gate" / "results.json").read_text())
    assert gate["network"]["intent_summary"] and gate["seeds"][0]["bc_data"] == rows[1]["bc_data"]
    assert gate["seeds"][0]["trained_frames"] == rows[1]["trained_frames"]
    assert gate["seeds"][0]["iteration_validation"] == rows[1]["validation"]
    with pytest.raises(SystemExit):
        dagger_retrain.main(["--run", str(out), "--iteration", "2", "--out", str(tmp_path / "x")])

    def must_not_run(*a, **k):
        raise AssertionError("a finished step ran again")

    monkeypatch.setattr(dagger, "run_one", must_not_run)
    monkeypatch.setattr(dagger, "collect_iteration", must_not_run)
    monkeypatch.setattr(learning_experiments, "_drive", must_not_run)  # validation and test: read back
    assert dagger.main(argv) == 0
    again = json.loads((docs / "results.json").read_text())
    assert again["curves"] == res["curves"] and again["evaluations"] == res["evaluations"]
    with pytest.raises(ValueError, match="bc_steps"):
        dagger.main([("151" if prev == "--bc-steps" else a) for prev, a in zip(["", *argv], argv)])


class StandStill:
    """Holds the brake: the executor a stuck clone is."""

    def reset(self, env) -> None:
        """A driver without state: nothing to set up for a new episode."""

    def act(self, timestep) -> np.ndarray:
        return np.array([0.0, 1.0, 0.0])


def test_collection_ends_a_stalled_episode_and_records_intentions():
    from agents.drivers.base import register_driver

    register_driver("test_stand_still", __name__, "StandStill")
    cfg = CollectConfig(ShortDrive.name, episodes=1, seed=6, max_steps=200, executor="test_stand_still",
                        stall_s=3.0, intention="ground_truth", reward=False)
    td, _, m = collect(cfg, progress=False)
    ep = m["per_episode"][0]
    assert ep["status"] == "stalled" and ep["steps"] < 200  # ended by the stall rule, not the step cap
    assert bool(td["truncated"][-1]) and not bool(td["terminated"][-1])
    assert m["stall_s"] == 3.0 and m["intention"] == "ground_truth"
    assert td["observation", "pedestrian_intent"].shape == (len(td), 4, 5)  # nobody on this road: all zero
    assert float(td["observation", "pedestrian_intent"].abs().sum()) == 0.0


@pytest.mark.parametrize("kwargs, name", [({"intention": "psychic"}, "intention"), ({"stall_s": 0.0}, "stall_s"),
                                          ({"stall_s": float("inf")}, "stall_s")])
def test_bad_intention_and_stall_settings_name_themselves(kwargs, name):
    with pytest.raises(ValueError, match=name):
        CollectConfig(ShortDrive.name, **kwargs)


def test_datasets_with_other_columns_do_not_mix(tmp_path):
    from agents.data.store import DatasetError, load_dataset

    collect(CollectConfig(ShortDrive.name, episodes=1, seed=7, max_steps=3, reward=False), tmp_path / "a",
            progress=False)
    collect(CollectConfig(ShortDrive.name, episodes=1, seed=8, max_steps=3, reward=False, intention="ground_truth"),
            tmp_path / "b", progress=False)
    with pytest.raises(DatasetError, match="pedestrian_intent"):
        load_dataset([tmp_path / "a", tmp_path / "b"])


class OtherShortDrive(ShortDrive):
    """Another task on the same town (its episodes are the other-task data of a ShortDrive run)."""

    name = "dagger_other_short_drive"

    @classmethod
    def default_config(cls, **options):
        return super().default_config(**{"end_s": 30.0, **options})


tasks.register(OtherShortDrive.name, __name__, "OtherShortDrive")


def test_other_task_data_is_cloned_beside_the_task_and_charged(tmp_path):
    from agents.data.store import load_dataset
    from agents.scripts import dagger

    other = tmp_path / "other"
    collect(CollectConfig(OtherShortDrive.name, episodes=1, seed=4000, intention="ground_truth"), other,
            progress=False)
    n_other = json.loads((other / "manifest.json").read_text())["transitions"]
    out = tmp_path / "out"
    argv = ["--task", ShortDrive.name, "--out", str(out), "--iterations", "0", "--expert-episodes", "1",
            "--bc-steps", "20", "--val-episodes", "1", "--test-episodes", "1", "--intention-obs", "ground_truth",
            "--other-task-data", str(other)]
    assert dagger.main(argv) == 0
    res = json.loads((out / "results.json").read_text())
    own = json.loads((out / "data" / f"{ShortDrive.name}-noisy" / "manifest.json").read_text())["transitions"]
    assert res["other_task_frames"] == {OtherShortDrive.name: n_other}
    assert res["expert_frames"] == own + n_other == res["curves"][0][0]["frames"]
    clone = load_dataset(res["curves"][0][0]["bc_data"][0])  # the completed episodes of both tasks
    assert clone.manifests[0]["subset_of"] == [str(out / "data" / f"{ShortDrive.name}-noisy"), str(other)]
    assert len(clone.transitions) == res["expert_frames_cloned"] == own + n_other  # both episodes completed
    assert f"{n_other} are other tasks' expert episodes ({OtherShortDrive.name} {n_other})" in dagger.markdown(res)
    # the task's own episodes given as other-task data are refused, naming the set
    cfg = dagger.DaggerConfig(task=OtherShortDrive.name, iterations=0, other_task_data=(str(other),))
    with pytest.raises(ValueError, match="other-task data .*other"):
        dagger.check_seeds(cfg, [str(other)])


def test_test_pick_chooses_by_validation_alone():
    from agents.scripts.dagger import DaggerConfig, picked, test_summary

    def row(it, ds, frames):
        return {"iteration": it, "frames": frames, "validation": {"driving_score": ds},
                "wall_s": {"collect": 1.0, "train": 1.0, "validate": 1.0}}

    seed0 = [row(0, 30.0, 100), row(1, 70.0, 150), row(2, 50.0, 200)]
    seed1 = [row(0, 40.0, 100), row(1, 40.0, 150), row(2, 20.0, 200)]  # a tie: the earlier iteration
    last, best = DaggerConfig(test_pick="last"), DaggerConfig(test_pick="best_validation")
    assert picked(last, seed0)["iteration"] == 2 and picked(best, seed0)["iteration"] == 1
    assert picked(best, seed1)["iteration"] == 0
    test = [{"route_completion": 50.0, "driving_score": 40.0, "extended_driving_score": 30.0, "collisions": 0,
             "completed": False}]
    summary = test_summary(best, "dagger", {"dagger_seed0": test, "dagger_seed1": test}, [seed0, seed1])
    assert summary["iterations"] == [1, 0] and summary["env_frames"] == 125.0  # the picked policies' own
    assert summary["run_env_frames"] == 200.0  # what the run spent to choose them
    assert summary["wall_s_mean"] == 9.0  # every iteration ran to choose: 3 x 3 s per seed
    assert test_summary(last, "dagger", {"dagger_seed0": test}, [seed0])["wall_s_mean"] == 9.0


def test_shipped_dagger_policy_loads_weights_only_and_drives_the_route():
    from agents.scripts.utils import load_policy

    path = "assets/policies/dagger_bus_route.pt"
    torch.load(path, weights_only=True)
    drv = make_driver(f"policy:{path}")
    assert drv.intention_obs == "ground_truth" and load_policy(path)[1]["network"]["lead"]
    env = tasks.load("bus_route", seed=1000000)
    ts = env.reset()
    drv.reset(env)
    for _ in range(30):
        a = np.asarray(drv.act(ts))
        assert a.shape == (3,) and np.all(np.isfinite(a))
        ts = env.step(a)
    assert env.task.world.ego_speed > 0.5  # it pulls away from the start
