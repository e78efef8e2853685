"""The `unicve-sim` command: every subcommand has --help, errors are one clear line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from unicve_sim.cli import build_parser, main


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


def test_list_names_the_tasks(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "free_drive" in out and "empty town" in out


def test_unknown_task_is_a_clear_error(capsys):
    assert main(["run", "nope", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'nope'" in err and "free_drive" in err and "Traceback" not in err


def test_unknown_driver_is_a_clear_error(capsys):
    assert main(["run", "free_drive", "--driver", "nobody", "--no-progress"]) == 2
    assert "unknown driver 'nobody'" in capsys.readouterr().err


def test_console_script_entry_point():
    out = subprocess.run([sys.executable, "-m", "unicve_sim.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "vehicle-report" in out.stdout


def test_short_demo_writes_video_metrics_and_frame(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--max-steps", "20"]) == 0
    assert (tmp_path / "demo.mp4").stat().st_size > 10_000
    assert (tmp_path / "demo_frame.png").exists()
    metrics = json.loads((tmp_path / "demo_metrics.json").read_text())
    assert {"route_completion", "driving_score", "infraction_penalty"} <= set(metrics["result"])
    assert "route completion" in capsys.readouterr().out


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
