"""The meshcat view: scene geometry from MuJoCo, the HTML replay in headless Chromium, the local server.

The browser check needs Debian's ``chromium``: without it the check is skipped (the reason shows in
pytest's summary), except where ``CI=true``, where it fails (``.ci/run`` installs Chromium first).
"""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
from pathlib import Path

import mujoco
import numpy as np
import pytest

from unicve_sim.render.meshcat_view import LocalMeshcatServer
from unicve_sim.render.replay import ReplayRecorder, SceneTreeWindow, record_replay
from unicve_sim.render.scene import (
    ROOT,
    SceneModel,
    ViewConfig,
    _skeleton_sites,
    setup_commands,
    update_commands,
)
from unicve_sim.skeleton import JOINT_NAMES

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_NEEDED = "headless Chromium is needed for the browser check of the HTML replay: apt-get install -y chromium"
CHROMIUM_FLAGS = ["--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--no-first-run"]


@pytest.fixture(scope="module")
def env():
    import tasks

    e = tasks.load("free_drive", seed=0)
    yield e
    e.close()


def require_chromium() -> None:
    """Skip without Chromium, unless CI=true: there the browser check is mandatory."""
    if Path(CHROMIUM).exists():
        return
    if os.environ.get("CI", "").strip().lower() == "true":
        pytest.fail(f"{CHROMIUM_NEEDED} (CI=true: this check may not be skipped)")
    pytest.skip(f"{CHROMIUM_NEEDED} (skipped here; mandatory where CI=true, which .ci/run sets)")


@pytest.fixture(scope="module")
def replay_page(env, tmp_path_factory):
    """A 20-step HTML replay of free_drive, with LiDAR snapshots at frames 0, 10 and 20."""
    from agents.drivers import make_driver

    folder = tmp_path_factory.mktemp("replay")
    page = folder / "replay.html"
    out = record_replay(env, make_driver("pure_pursuit"), page, max_steps=20, lidar_every=10)
    return page, out


def screenshot(page: Path, out: Path, tmp: Path, budget_ms: int = 5000) -> np.ndarray:
    """Load ``page`` in headless Chromium and return its 800 x 600 screenshot as an RGB array."""
    from PIL import Image

    require_chromium()
    # headless Chromium now and then never settles its virtual time budget (WebGL on SwiftShader) and
    # hangs: a fresh profile and a second try, rather than one long wait
    for attempt in range(3):
        profile = tmp / f"profile-{out.stem}-{attempt}"
        cmd = [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--screenshot={out}",
               "--window-size=800,600", f"--virtual-time-budget={budget_ms}", page.resolve().as_uri()]
        try:
            subprocess.run(cmd, check=True, timeout=60, capture_output=True)
            break
        except subprocess.TimeoutExpired:
            if attempt == 2:
                raise
    return np.asarray(Image.open(out).convert("RGB")).astype(np.int32)


def scene_fractions(img: np.ndarray) -> dict[str, float]:
    """Shares of road-grey pixels and of bright, unsaturated ones (buildings, sidewalks, the bus)."""
    hi, lo = img.max(axis=-1), img.min(axis=-1)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    road = (hi - lo < 14) & (hi > 25) & (hi < 110)
    sky = (b > r + 25) & (b > 150)
    grass = (g > r + 15) & (g > b + 15)
    bright = (hi > 120) & ~sky & ~grass & (hi - lo < 90)
    return {"road": float(road.mean()), "bright": float(bright.mean()), "std": float(img.std()),
            "colours": float(len(np.unique(img.reshape(-1, 3) // 8, axis=0)))}


def shows_the_town(img: np.ndarray) -> bool:
    f = scene_fractions(img)
    return f["std"] > 20 and f["road"] > 0.05 and f["bright"] > 0.05 and f["colours"] > 60


def page_commands(html: str) -> list[dict]:
    import umsgpack

    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def test_scene_model_merges_static_geoms_and_moves_bodies(env):
    env.reset()
    scene = SceneModel(env.physics, ViewConfig(lidar=False))
    model, data = env.physics.model.ptr, env.physics.data.ptr
    paths = [p for p, _ in scene.setup]
    assert {f"/{ROOT}/static/ground", f"/{ROOT}/static/buildings", f"/{ROOT}/static/signals"} <= set(paths)
    # A few merged meshes for the whole static town, one mesh per moving body.
    assert len([p for p in paths if "/static/" in p]) <= 4
    bus = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in
           ("minibus/chassis", "minibus/wheel_fl", "minibus/wheel_fr", "minibus/wheel_rl", "minibus/wheel_rr")}
    assert set(scene.body_paths) == bus
    assert not any(scene.moving[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, model.body(b).name)]
                   for b in range(1, model.nbody) if model.body(b).name.startswith("signal_"))
    n_lamps = sum(1 for g in range(model.ngeom) if re.search(r"_lamp\d$", model.geom(g).name or ""))
    assert len(scene.lamps) == n_lamps > 0
    for _ in range(10):
        env.step(np.array([0.8, 0.0, 0.1]))
    up = scene.update(env.physics)
    chassis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "minibus/chassis")
    t = up.transforms[scene.body_paths[chassis]]
    np.testing.assert_allclose(t[:3, 3], data.xpos[chassis])
    np.testing.assert_allclose(t[:3, :3], data.xmat[chassis].reshape(3, 3))
    # The follow camera keeps the bus at the origin of the view: the world moves by its inverse pose.
    root = up.transforms[f"/{ROOT}"]
    np.testing.assert_allclose((root @ np.append(data.xpos[chassis], 1.0))[:2], 0.0, atol=1e-9)
    lit = [p for p, v in up.visible.items() if v]
    assert 0 < len(lit) < len(scene.lamps)  # one lamp of each signal head is on


def test_driver_paths_and_skeleton_sites():
    xml = "<mujoco><worldbody><body name='p' pos='1 2 0'><freejoint/><geom size='0.1'/>" + "".join(
        f"<site name='ped/ntu_{j}' pos='0 0 {0.05 * i}'/>" for i, j in enumerate(reversed(JOINT_NAMES))) + \
        "</body></worldbody></mujoco>"
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    sites = _skeleton_sites(model)
    assert sites.shape == (1, 25)
    assert [model.site(int(i)).name for i in sites[0]] == [f"ped/ntu_{j}" for j in JOINT_NAMES]
    scene = SceneModel((model, data), ViewConfig(lidar=False, follow=False))

    class Planner:
        def __init__(self) -> None:
            self.planned_path = np.array([[0.0, 0.0], [5.0, 1.0], [10.0, 3.0]])
            self.predicted_paths = {"car_0": np.array([[20.0, 0.0], [15.0, 0.0]])}

    planner = Planner()
    up = scene.update((model, data), planner)
    assert {f"/{ROOT}/plan", f"/{ROOT}/predicted/0", f"/{ROOT}/skeletons"} <= set(up.objects)
    seg = up.objects[f"/{ROOT}/skeletons"].geometry.position
    assert seg.shape == (3, 2 * 24)  # 24 bones, two ends each
    planner.planned_path = np.array([[0.0, np.nan], [1.0, 1.0]])
    with pytest.raises(ValueError, match="planned_path"):
        scene.update((model, data), planner)


def test_html_replay_is_written_with_the_scene_and_its_animation(replay_page):
    page, out = replay_page
    assert page.exists() and out["frames"] == 21
    assert sorted(p.name for p in page.parent.iterdir()) == ["replay.html"]  # written atomically, no leftovers
    html = page.read_text(encoding="utf-8")
    cmds = page_commands(html)
    kinds = [c["type"] for c in cmds]
    assert kinds.count("set_animation") == 1
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    assert {f"/{ROOT}/static/ground", f"/{ROOT}/static/buildings", f"/{ROOT}/bodies/minibus:chassis"} <= objects
    assert any(p.endswith("/lidar/points") for p in objects)  # LiDAR snapshots at frames 0, 10, 20
    anim = next(c for c in cmds if c["type"] == "set_animation")
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    chassis = clips[f"/{ROOT}/bodies/minibus:chassis"]
    position = next(t for t in chassis["tracks"] if t["name"] == ".position")
    assert len(position["keys"]) == 21
    ys = [k["value"][1] for k in position["keys"]]
    assert ys[-1] > ys[0] + 1.0  # the bus drives north along the south avenue


def test_chromium_shows_the_replayed_scene(env, replay_page, tmp_path):
    require_chromium()
    page, _ = replay_page
    img = screenshot(page, tmp_path / "replay.png", tmp_path)
    assert img.shape == (600, 800, 3)
    assert shows_the_town(img), scene_fractions(img)

    # The check can fail: the same viewer with the settings but no scene is a blank canvas.
    window = SceneTreeWindow()
    for cmd in setup_commands(SceneModel(env.physics, ViewConfig(lidar=False))):
        if cmd.lower()["type"] == "set_property":
            window.send(cmd)
    blank = tmp_path / "blank.html"
    blank.write_text(window.get_scene(), encoding="utf-8")
    assert not shows_the_town(screenshot(blank, tmp_path / "blank.png", tmp_path, 2000))


def test_live_server_listens_on_localhost_only(env):
    env.reset()
    scene = SceneModel(env.physics, ViewConfig(lidar=False))
    with LocalMeshcatServer() as server:
        assert server.web_url.startswith("http://127.0.0.1:")
        ports = {int(u.rsplit(":", 1)[1].split("/")[0]) for u in (server.zmq_url, server.web_url)}
        listening = _listening_addresses()
        for port in ports:
            assert listening.get(port) == {"127.0.0.1"}, (port, listening.get(port))
        window = server.window()
        for cmd in setup_commands(scene):
            window.send(cmd)
        env.step(np.array([0.5, 0.0, 0.0]))
        for cmd in update_commands(scene.update(env.physics), {}):
            window.send(cmd)
        proc = server.proc
    assert proc.poll() is not None  # the server is gone with the context


def _listening_addresses() -> dict[int, set[str]]:
    """port -> local IPv4/IPv6 addresses of TCP sockets in LISTEN state (from /proc/net)."""
    out: dict[int, set[str]] = {}
    for name, v6 in (("tcp", False), ("tcp6", True)):
        path = Path("/proc/net") / name
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            parts = line.split()
            local, state = parts[1], parts[3]
            if state != "0A":  # LISTEN
                continue
            addr, port = local.split(":")
            if v6:
                ip = "::1" if addr == "00000000000000000000000001000000" else (
                    "::" if set(addr) == {"0"} else addr)
            else:
                ip = ".".join(str(int(addr[i:i + 2], 16)) for i in (6, 4, 2, 0))
            out.setdefault(int(port, 16), set()).add(ip)
    return out


def test_view_html_writes_the_page_and_exits_without_a_server(tmp_path, monkeypatch, capsys):
    import unicve_sim.render.meshcat_view as view
    from unicve_sim.cli import main

    def no_server(*a, **k):
        raise AssertionError("`view --html PATH` started the live server")

    monkeypatch.setattr(view, "LocalMeshcatServer", no_server)
    page = tmp_path / "view.html"
    assert main(["view", "free_drive", "--html", str(page), "--max-steps", "3", "--no-lidar"]) == 0
    assert page.stat().st_size > 100_000
    out = capsys.readouterr()
    assert f"wrote {page}" in out.out and "until Ctrl-C" not in out.out
    assert "route|" in out.err  # the progress bar of the episode
    old = tmp_path / "old.html"  # the old spelling still works
    assert main(["view", "free_drive", "--no-live", "--html", str(old), "--max-steps", "1", "--no-lidar",
                 "--no-progress"]) == 0
    assert old.exists()
    assert main(["view", "free_drive", "--no-live"]) == 2  # nothing to show: a clear error, not a hang
    assert main(["view", "free_drive", "--live", "--no-live", "--html", str(old)]) == 2
    assert "contradict" in capsys.readouterr().err


def test_view_serves_live_only_when_asked_or_without_a_page():
    from unicve_sim.cli import build_parser
    from unicve_sim.render.meshcat_view import live_wanted

    def wanted(*argv):
        return live_wanted(build_parser().parse_args(["view", "free_drive", *argv]))

    assert wanted() is True
    assert wanted("--html", "x.html") is False
    assert wanted("--html", "x.html", "--live") is True


def test_replay_recorder_rejects_bad_settings():
    with pytest.raises(ValueError, match="lidar_every"):
        ReplayRecorder(lidar_every=-1)
    with pytest.raises(RuntimeError, match="no frames"):
        ReplayRecorder().html()
