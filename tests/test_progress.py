"""The in-episode progress bar: it moves with the route, shows simulated time and speed, and can be fed
by any loop (run_episode, the viewer, data collection)."""

from __future__ import annotations

import io

import pytest

from unicve_sim.progress import EpisodeProgress, as_progress


def _last_line(buf: io.StringIO) -> str:
    return buf.getvalue().replace("\r", "\n").strip().splitlines()[-1]


def test_bar_shows_route_time_limit_speed_and_extras():
    buf = io.StringIO()
    bar = EpisodeProgress("bus_route/expert seed 3", file=buf, mininterval=0.0)
    bar.update(0.0, 0.0, limit_s=1480.0)
    bar.update(12.5, 30.0)
    bar.update(10.0, 30.1)  # route completion never goes back
    assert bar.route_completion == 12.5 and bar.sim_time_s == 30.1 and bar.sim_speed > 0
    line = _last_line(buf)
    assert line.startswith("bus_route/expert seed 3:") and " 12.5% route|" in line
    assert "t 30.1/1480 s sim" in line and "sim-s/s" in line
    bar.close(DS="97.0")
    assert "DS 97.0" in _last_line(buf)


def test_bar_redraws_at_most_every_mininterval_but_always_when_forced():
    buf = io.StringIO()
    bar = EpisodeProgress("x", file=buf, mininterval=3600.0)
    bar.update(1.0, 0.1)  # the first draw
    drawn = buf.getvalue()
    for k in range(2, 50):
        bar.update(float(k), 0.1 * k)
    assert buf.getvalue() == drawn  # nothing new within the interval
    bar.update(60.0, 6.0, force=True)
    assert " 60.0% route" in _last_line(buf)
    bar.close()


def test_disabled_bar_is_silent_and_bad_values_are_errors():
    buf = io.StringIO()
    bar = EpisodeProgress("x", file=buf, disable=True)
    bar.update(50.0, 1.0)
    bar.close()
    assert buf.getvalue() == ""
    live = EpisodeProgress("x", file=io.StringIO())
    with pytest.raises(ValueError, match="finite"):
        live.update(float("nan"), 1.0)
    live.close()
    with pytest.raises(ValueError, match="mininterval"):
        EpisodeProgress("x", mininterval=-1.0)
    assert as_progress(None, "x") is None and as_progress(False, "x") is None
    assert as_progress(live, "x") is live
    with pytest.raises(ValueError, match="progress must be"):
        as_progress("yes", "x")


def test_run_episode_feeds_a_bar_from_the_environment():
    import tasks
    from agents.drivers import make_driver
    from unicve_sim.runner import run_episode

    buf = io.StringIO()
    bar = EpisodeProgress("free_drive", file=buf, mininterval=0.0)
    env = tasks.load("free_drive", seed=0)
    try:
        run = run_episode(env, make_driver("pure_pursuit"), max_steps=20, seed=1, progress=bar)
    finally:
        env.close()
    assert run.record.meta["seed"] == 1 and run.timings["simulate"] > 0
    assert bar.sim_time_s == pytest.approx(2.0) and bar.route_completion == pytest.approx(
        run.record.result.route_completion)
    assert "t 2.0/" in _last_line(buf)  # the monitor's time limit is shown
    bar.close()  # a bar handed in is the caller's to close
