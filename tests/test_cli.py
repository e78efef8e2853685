"""The `unicve-sim` command: every subcommand has --help, every option says what it does and its default,
errors are one clear line, and every episode of a batch can be replayed alone from its seed."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from unicve_sim.cli import DELEGATED, build_parser, main


def _subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


@pytest.mark.parametrize("sub", _subcommands())
def test_every_subcommand_has_help(sub, capsys):
    with pytest.raises(SystemExit) as e:
        main([sub, "--help"])
    assert e.value.code == 0
    assert "usage: unicve-sim" in capsys.readouterr().out


def _own_parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    """Every parser of this package's commands, nested subcommands included. (``data`` and
    ``world-model`` belong to the learning stack's CLIs and are checked there.)"""
    import agents.recognition.cli as recognise
    import bench.run_all as bench
    import unicve_sim.cli_skeletons as skeletons
    import unicve_sim.datasets.skeletons as generate

    delegated = {name for name, _, _ in DELEGATED}
    out = []

    def walk(name: str, parser: argparse.ArgumentParser) -> None:
        out.append((name, parser))
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for sub, sp in a.choices.items():
                    if name == "unicve-sim" and sub in delegated:
                        continue  # a stub: the module's own parser is walked below
                    walk(f"{name} {sub}", sp)

    walk("unicve-sim", build_parser())
    walk("unicve-sim bench", bench.build_parser())
    walk("unicve-sim recognise", recognise.build_parser())
    walk("unicve-sim skeletons", skeletons.build_parser())
    walk("unicve-sim skeletons generate", generate.build_parser())
    return out


def test_every_option_of_every_subcommand_says_what_it_does_and_its_default():
    missing = []
    for name, parser in _own_parsers():
        for a in parser._actions:
            if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            label = f"{name} {'/'.join(a.option_strings) or a.dest}"
            if not a.help or a.help == argparse.SUPPRESS:
                missing.append(f"{label}: no help")
            elif a.option_strings and not a.required and "default" not in a.help:
                missing.append(f"{label}: help does not say the default")
    assert not missing, "\n".join(missing)


def test_run_help_lists_the_drivers_and_the_seeding(capsys):
    from agents.drivers import driver_names

    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert all(d in out for d in driver_names())
    assert "default: pure_pursuit" in out and "SEED + k" in out


def test_list_names_the_tasks(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "free_drive" in out and "empty town" in out


def test_unknown_task_is_a_clear_error(capsys):
    assert main(["run", "nope", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'nope'" in err and "free_drive" in err and "Traceback" not in err


@pytest.mark.parametrize("argv", [["run", "free_drive", "--no-progress"], ["demo", "--task", "free_drive"],
                                  ["view", "free_drive", "--html", "never.html", "--no-progress"]])
def test_unknown_driver_is_a_clear_error_listing_the_drivers(argv, capsys, tmp_path, monkeypatch):
    from agents.drivers import driver_names

    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--driver", "nobody"]) == 2
    err = capsys.readouterr().err
    assert "unknown driver 'nobody'" in err and "Traceback" not in err
    assert all(d in err for d in driver_names())
    assert not (tmp_path / "never.html").exists()


def test_episode_k_of_a_batch_is_the_single_run_seeded_seed_plus_k():
    """One environment reset three times (seeds 5, 6, 7) gives the episodes three fresh loads give."""
    from unicve_sim.cli import run_many

    batch, _ = run_many("car_following", "expert", 5, 3, progress=False, max_steps=30)
    assert [r.record.meta["seed"] for r in batch] == [5, 6, 7]
    assert [r.record.meta["episode"] for r in batch] == [0, 1, 2]
    for k in (2, 1):
        alone, _ = run_many("car_following", "expert", 5 + k, 1, progress=False, max_steps=30)
        a, b = batch[k].record.to_dict(), alone[0].record.to_dict()
        assert a["result"] == b["result"] and a["profiles"] == b["profiles"] and a["infractions"] == b["infractions"]
    # the seeds draw different episodes (the lead car's speed profile), so the check above can fail
    assert batch[0].record.to_dict()["profiles"] != batch[1].record.to_dict()["profiles"]


def test_run_prints_and_writes_each_episodes_seed(tmp_path, capsys):
    path = tmp_path / "run.json"
    assert main(["run", "car_following", "--driver", "expert", "--seed", "3", "--episodes", "2",
                 "--max-steps", "5", "--json", str(path)]) == 0
    out = capsys.readouterr()
    lines = [ln.split("|") for ln in out.out.splitlines() if ln.startswith(("| 0 ", "| 1 "))]
    assert [c[2].strip() for c in lines] == ["3", "4"]  # the seed column
    assert "seed 4" in out.err and "route|" in out.err  # a progress bar per episode, named by its seed
    run = json.loads(path.read_text())
    assert run["seeds"] == [3, 4] and [e["meta"]["seed"] for e in run["episodes"]] == [3, 4]
    assert main(["run", "car_following", "--seed", "-1", "--no-progress"]) == 2
    assert main(["run", "car_following", "--max-steps", "0", "--no-progress"]) == 2


def test_console_script_entry_point():
    out = subprocess.run([sys.executable, "-m", "unicve_sim.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "vehicle-report" in out.stdout


def test_short_demo_writes_video_metrics_and_frame(tmp_path, capsys):
    import imageio.v2 as imageio

    assert main(["demo", "--out", str(tmp_path), "--max-steps", "20"]) == 0
    assert (tmp_path / "demo.mp4").stat().st_size > 10_000
    metrics = json.loads((tmp_path / "demo_metrics.json").read_text())
    assert {"route_completion", "driving_score", "infraction_penalty"} <= set(metrics["result"])
    split = metrics["wall_split_s"]
    assert {"setup", "episode", "poster", "simulate", "capture", "render_cpu", "encode_cpu", "encoder_cpu"} <= set(split)
    assert all(v >= 0 for v in split.values()) and split["episode"] <= metrics["wall_s"]
    assert split["simulate"] + split["capture"] <= split["episode"]  # the episode's own thread
    out = capsys.readouterr()
    assert "route completion" in out.out and "simulate" in out.out and "render" in out.out
    assert "route|" in out.err  # the bar moves with the route, not with a count of episodes
    # the poster is frame 21 // 3 = 7 of the video
    reader = imageio.get_reader(tmp_path / "demo.mp4")
    try:
        seventh = reader.get_data(7)
    finally:
        reader.close()
    assert (imageio.imread(tmp_path / "demo_frame.png") == seventh).all()


def test_vehicle_report_json(tmp_path):
    path = tmp_path / "vr.json"
    assert main(["vehicle-report", "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    assert 4.0 <= rep["braking_mean_decel_mps2"] <= 9.0
    assert abs(rep["turn_radius_3mps_m"] / rep["kinematic_turn_radius_m"] - 1) < 0.15


def test_plot_draws_profiles_of_a_run(tmp_path):
    import tasks
    from agents.drivers import PurePursuitDriver
    from unicve_sim.io import atomic_write_json
    from unicve_sim.runner import run_episode

    rec = run_episode(tasks.load("free_drive", seed=0), PurePursuitDriver(), max_steps=30).record.to_dict()
    rec["meta"] = {**rec["meta"], "phases": [[1.0, "start"]]}
    run_json = tmp_path / "run.json"
    atomic_write_json(run_json, {"episodes": [rec]})
    png = tmp_path / "p.png"
    assert main(["plot", str(run_json), "--out", str(png)]) == 0
    import imageio.v2 as imageio

    img = imageio.imread(png)
    assert img.shape[0] > 200 and img.std() > 10
    assert main(["plot", str(run_json), "--index", "3"]) == 2  # clear error, no traceback
