"""Render the pedestrian docs: one skeleton plot per behaviour class, a class mosaic video, a scene video.

- ``skeleton_<class>.png``: the class's NTU-25 skeleton from the front and the side at six instants of a
  4 s window, and the height of head and wrists over the window (clean kinematics, the dataset's model).
- ``classes.mp4`` / ``classes.png``: the eight classes performed by physics-driven pedestrians (position
  servos and root springs stepping in MuJoCo), 2 x 4 tiles, each tile following its pedestrian.
- ``scene.mp4`` / ``scene.png``: the benchmark scene, a bus-sized box passing six scripted pedestrians
  and hitting the one who steps out (it becomes a ragdoll).

    .venv/bin/python docs/pedestrians/make_media.py
"""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import imageio.v2 as imageio
import matplotlib

import unicve_sim  # noqa: F401  (sets MUJOCO_GL=egl before dm_control loads)

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from dm_control import mjcf  # noqa: E402
from dm_control.mujoco import MovableCamera, wrapper  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from unicve_sim.behaviours.motions import CLASS_DEFINITIONS, Behaviour, Motion, MotionParams, Style  # noqa: E402
from unicve_sim.entities.flat_ground import FlatGround  # noqa: E402
from unicve_sim.entities.pedestrian import Pedestrian, PedestrianAppearance  # noqa: E402
from unicve_sim.skeleton import BONES, JOINT_INDEX, PARTS  # noqa: E402

OUT = Path(__file__).resolve().parent
FPS = 10
SECONDS = 4.0
PART_COLOURS = {
    "trunk": "k",
    "left_arm": "tab:red",
    "right_arm": "tab:blue",
    "left_leg": "tab:orange",
    "right_leg": "tab:cyan",
}


def _scene_option():
    opt = wrapper.core.MjvOption()
    opt.geomgroup[:] = [1, 1, 1, 1, 0, 0]
    return opt


def _params(behaviour: Behaviour, seed: int) -> MotionParams:
    p = MotionParams.sample(behaviour, np.random.default_rng(seed), style=Style(), onset_range=(0.3, 0.3))
    return MotionParams(**{**p.__dict__, "handedness": 1, "variant": 0})


def _bone_colour(c: int, p: int) -> str:
    for name, joints in PARTS.items():
        if c in joints and (p in joints or name == "trunk"):
            return PART_COLOURS[name]
    return "k"


def skeleton_plots() -> list[Path]:
    """Kinematic skeletons of each class (front and side strips, head and wrist heights)."""
    rng = np.random.default_rng(7)
    arena = FlatGround()
    ped = Pedestrian(name="pedestrian_0", rng=rng, appearance=PedestrianAppearance(), style=Style())
    arena.attach(ped)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    ped.after_compile(physics, None)
    m, d = physics.model.ptr, physics.data.ptr
    sites = np.asarray(physics.bind(ped.joint_sites).element_id)
    qidx = ped.qpos_indices(physics)
    t = 1.0 + np.arange(int(SECONDS * FPS)) / FPS
    written = []
    for b in Behaviour:
        motion = Motion(b, _params(b, int(b)), Style())
        pose = motion.pose(t, ped.body)
        root = np.outer(motion.nominal_speed() * (t - t[0]), [1.0, 0.0])
        rows = ped.kinematic_qpos(physics, root, np.zeros(len(t)), pose)
        joints = np.zeros((len(t), 25, 3))
        for k, row in enumerate(rows):
            d.qpos[qidx] = row
            mujoco.mj_kinematics(m, d)
            joints[k] = d.site_xpos[sites]
        fig = plt.figure(figsize=(11, 4.2))
        gs = fig.add_gridspec(2, 3, width_ratios=[2.2, 2.2, 1.4])
        ax_front, ax_side, ax_h = (
            fig.add_subplot(gs[:, 0]),
            fig.add_subplot(gs[:, 1]),
            fig.add_subplot(gs[:, 2]),
        )
        picks = np.linspace(0, len(t) - 1, 6).astype(int)
        for n, k in enumerate(picks):
            j = joints[k]
            for c, p in BONES:
                col = _bone_colour(c, p)
                # front view (the pedestrian faces +x, we face it: its left hand, +y, is on our right)
                ax_front.plot(j[[c, p], 1] + 0.9 * n, j[[c, p], 2], color=col, lw=1.6)
                ax_side.plot(j[[c, p], 0] - root[k, 0] + 1.0 * n, j[[c, p], 2], color=col, lw=1.6)
            ax_front.text(0.9 * n, -0.12, f"{t[k] - t[0]:.1f}s", ha="center", fontsize=7)
        for ax, title in ((ax_front, "front"), (ax_side, "side (body-centred)")):
            ax.set_aspect("equal")
            ax.set_title(title, fontsize=9)
            ax.set_ylim(-0.2, 2.3)
            ax.axhline(0.0, color="0.7", lw=0.8)
            ax.set_xticks([])
        for name, col in (("head", "k"), ("wrist_left", "tab:red"), ("wrist_right", "tab:blue")):
            ax_h.plot(t - t[0], joints[:, JOINT_INDEX[name], 2], color=col, label=name)
        # head turn: direction of neck -> head against the facing given by the shoulder line
        sh = joints[:, JOINT_INDEX["shoulder_left"], :2] - joints[:, JOINT_INDEX["shoulder_right"], :2]
        face = np.arctan2(-sh[:, 0], sh[:, 1])
        hd = joints[:, JOINT_INDEX["head"], :2] - joints[:, JOINT_INDEX["neck"], :2]
        turn = np.degrees(np.angle(np.exp(1j * (np.arctan2(hd[:, 1], hd[:, 0]) - face))))
        ax_t = ax_h.twinx()
        ax_t.plot(t - t[0], turn, color="tab:green", ls="--", label="head turn")
        ax_t.set_ylim(-120, 120)
        ax_t.set_ylabel("head turn (deg)", color="tab:green", fontsize=8)
        ax_h.set_xlabel("time (s)")
        ax_h.set_ylabel("height (m)")
        ax_h.set_ylim(0.5, 2.3)
        ax_h.legend(fontsize=7, loc="lower right")
        ax_h.set_title("joint heights", fontsize=9)
        fig.suptitle(textwrap.fill(f"{int(b)} {b.name.lower()}: {CLASS_DEFINITIONS[b]}", 120), fontsize=9)
        fig.tight_layout()
        path = OUT / f"skeleton_{b.name.lower()}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def class_video(size: int = 240) -> list[Path]:
    """The eight classes performed by physics-driven pedestrians, one tile each."""
    rng = np.random.default_rng(3)
    arena = FlatGround()
    peds = []
    for i, _ in enumerate(Behaviour):
        p = Pedestrian(name=f"pedestrian_{i}", rng=rng)
        arena.attach(p)
        peds.append(p)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    headings = []
    for i, (p, b) in enumerate(zip(peds, Behaviour)):
        p.after_compile(physics, None)
        p.set_motion(Motion(b, _params(b, 10 + i), p.style), 0.0, blend=0.0)
        heading = 0.0 if b in (Behaviour.WALK, Behaviour.CROSS_WALK, Behaviour.RUN_CROSS) else -math.pi / 2
        p.place(physics, (12.0 * i - (8.0 if b == Behaviour.RUN_CROSS else 3.0), 0.0), heading)
        headings.append(heading)
    cams = [MovableCamera(physics, size, size) for _ in peds]
    opt = _scene_option()
    frames = []
    steps_per_frame = int(round(1.0 / FPS / physics.model.opt.timestep))
    for k in range(int(SECONDS * FPS)):
        for _ in range(steps_per_frame):
            for p in peds:
                p.update(physics, float(physics.data.time))
            physics.step()
        tiles = []
        for p, cam, b, h in zip(peds, cams, Behaviour, headings):
            x, y, _ = p.pelvis_pose(physics)
            cam.set_pose((x, y, 0.95), 4.2, math.degrees(h) + 145.0, -8.0)  # front three-quarter view
            tile = cam.render(scene_option=opt).copy()
            _label(tile, b.name.lower())
            tiles.append(tile)
        rows = [np.concatenate(tiles[r * 4 : (r + 1) * 4], axis=1) for r in range(2)]
        frames.append(np.concatenate(rows, axis=0))
    mp4 = OUT / "classes.mp4"
    imageio.mimwrite(mp4, frames, fps=FPS, quality=7, macro_block_size=8)
    png = OUT / "classes.png"
    imageio.imwrite(png, frames[25])
    return [mp4, png]


def _label(img: np.ndarray, text: str) -> None:
    """Burn a small label into the top-left corner (matplotlib's font, no extra dependency)."""
    fig = plt.figure(figsize=(1.6, 0.22), dpi=100)
    fig.text(0.02, 0.2, text, fontsize=9, color="white")
    fig.patch.set_facecolor("black")
    fig.canvas.draw()
    lab = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    plt.close(fig)
    h, w = min(lab.shape[0], img.shape[0]), min(lab.shape[1], img.shape[1])
    img[:h, :w] = lab[:h, :w]


def scene_video(seconds: float = 12.0) -> list[Path]:
    """The benchmark scene from a chase view: scripts, the hit, the ragdoll."""
    from bench.bench_pedestrians import build_scene, control_step

    scene = build_scene(seed=0)
    physics = scene.physics
    cam = MovableCamera(physics, 360, 640)
    opt = _scene_option()
    frames = []
    for _ in range(int(seconds * FPS)):
        control_step(scene)
        bus_x = float(physics.data.qpos[scene.bus_joint])
        cam.set_pose((min(max(bus_x + 10.0, 8.0), 30.0), 0.0, 0.5), 20.0, -120.0, -25.0)
        frames.append(cam.render(scene_option=opt).copy())
    mp4 = OUT / "scene.mp4"
    imageio.mimwrite(mp4, frames, fps=FPS, quality=7, macro_block_size=8)
    png = OUT / "scene.png"
    hit = [c.time_s for c in scene.collisions()]
    imageio.imwrite(png, frames[min(len(frames) - 1, int((hit[0] + 0.6) * FPS) if hit else 70)])
    return [mp4, png]


def main() -> int:
    for path in skeleton_plots() + class_video() + scene_video():
        print(path.relative_to(ROOT))
    return 0


if __name__ == "__main__":
    sys.exit(main())
