"""Skeletons as data: NTU layout, pinhole projection, ray-cast visibility, and the dataset generator."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from dm_control import mjcf

from unicve_sim.behaviours.motions import Behaviour, Motion, MotionParams
from unicve_sim.constants import GROUP_VEHICLE
from unicve_sim.datasets.skeletons import (
    META_NAME,
    NPZ_NAME,
    SkeletonDatasetConfig,
    balanced_design,
    generate_skeleton_dataset,
    load_skeleton_dataset,
    main,
    split_indices,
)
from unicve_sim.entities.flat_ground import FlatGround
from unicve_sim.entities.pedestrian import Pedestrian
from unicve_sim.sensors import cameras, pinhole
from unicve_sim.sensors.skeleton_view import SkeletonView, SkeletonViewConfig, default_pedestrian_views
from unicve_sim.skeleton import (
    BONES,
    CENTER,
    FLIP,
    JOINT_INDEX,
    JOINT_NAMES,
    NUM_JOINTS,
    PARENTS,
    PARTS,
    adjacency,
    bone_lengths,
)


# ------------------------------------------------------------------------------------------ layout
def test_ntu_layout_is_a_tree_rooted_at_spine_shoulder():
    assert NUM_JOINTS == 25 and CENTER == 20 and JOINT_NAMES[CENTER] == "spine_shoulder"
    assert JOINT_NAMES[0] == "spine_base" and JOINT_NAMES[3] == "head" and JOINT_NAMES[24] == "thumb_right"
    assert len(BONES) == 24
    for j in range(NUM_JOINTS):  # every joint reaches the centre through its parents, without cycles
        seen, k = set(), j
        while k != CENTER:
            assert k not in seen
            seen.add(k)
            k = PARENTS[k]
    a = adjacency(self_loops=False)
    assert np.array_equal(a, a.T) and a.sum() == 48
    assert sorted(j for p in PARTS.values() for j in p) == list(range(NUM_JOINTS))
    assert JOINT_NAMES[FLIP[JOINT_INDEX["hand_tip_left"]]] == "hand_tip_right"
    assert FLIP[CENTER] == CENTER
    with pytest.raises(ValueError, match="25"):
        bone_lengths(np.zeros((3, 24, 3)))


def test_entity_sites_follow_the_ntu_order():
    ped = Pedestrian(name="pedestrian_0", rng=np.random.default_rng(0))
    assert [s.name for s in ped.joint_sites] == [f"ntu_{n}" for n in JOINT_NAMES]


# ----------------------------------------------------------------------------------------- pinhole
def test_projection_matches_a_hand_computed_pinhole_example():
    # a MuJoCo camera at (0, 0, 0) looking along world +x with +z up: its axes (x right, y up, z back)
    # are world (0, -1, 0), (0, 0, 1), (-1, 0, 0) -> cam_xmat has them as columns
    xmat = np.array([[0, 0, -1], [-1, 0, 0], [0, 1, 0]], dtype=float)
    k = pinhole.intrinsic_matrix(90.0, 320, 240)  # f = 120 / tan(45 deg) = 120, centre (159.5, 119.5)
    np.testing.assert_allclose(k, [[120, 0, 159.5], [0, 120, 119.5], [0, 0, 1]])
    r, t = pinhole.extrinsics_from_mujoco(np.zeros(3), xmat.ravel())
    pts = np.array([[10.0, -2.0, 1.0], [-5.0, 0.0, 0.0], [1.0, -10.0, 0.0]])
    uv, depth, front = pinhole.project_points(pts, k, r, t)
    # 2 m to the right and 1 m up at 10 m: u = 159.5 + 120 * 2 / 10, v = 119.5 - 120 * 1 / 10
    np.testing.assert_allclose(uv[0], [183.5, 107.5])
    np.testing.assert_allclose(depth, [10.0, -5.0, 1.0])
    assert front.tolist() == [True, False, True]
    assert np.all(np.isnan(uv[1]))
    assert pinhole.in_image(uv, 320, 240).tolist() == [True, False, False]
    np.testing.assert_allclose(pinhole.normalise_uv(uv[0], 320, 240), [184.0 / 320, 108.0 / 240])
    np.testing.assert_allclose(pinhole.camera_centre(r, t), 0.0, atol=1e-12)


def test_pinhole_agrees_with_the_camera_rig_calibration():
    rng = np.random.default_rng(0)
    for spec in default_pedestrian_views():
        cam_from_ego = cameras.camera_from_ego(spec)
        k_rig = cameras.intrinsics(spec)
        pts = rng.uniform([-5, -20, 0], [40, 20, 3], size=(50, 3))
        ref = cameras.project_points(k_rig, cam_from_ego, pts)
        r, t = pinhole.extrinsics_from_transform(cam_from_ego)
        uv, depth, front = pinhole.project_points(
            pts, pinhole.intrinsic_matrix(spec.fovy_deg, spec.width, spec.height), r, t
        )
        np.testing.assert_allclose(uv[front], ref.uv[ref.in_front], atol=1e-9)
        np.testing.assert_array_equal(front, ref.in_front)
        np.testing.assert_array_equal(pinhole.in_image(uv, spec.width, spec.height), ref.in_image)


def test_pinhole_rejects_bad_input():
    with pytest.raises(ValueError, match="fovy"):
        pinhole.intrinsic_matrix(180.0, 320, 240)
    with pytest.raises(ValueError, match="width"):
        pinhole.intrinsic_matrix(60.0, 0, 240)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        pinhole.project_points(np.zeros((4, 2)), np.eye(3), np.eye(3), np.zeros(3))


# -------------------------------------------------------------------------------------- visibility
def _view_scene(occluder: str | None, ped_xy=(12.0, 0.0)):
    """One pedestrian 12 m ahead of a camera at 1.5 m height looking along +x; optional occluder."""
    arena = FlatGround()
    if occluder == "box":  # a 1.0 m high wall half-way, hiding the legs but not the chest and head
        arena.mjcf_model.worldbody.add(
            "geom",
            name="obstacle_wall",
            type="box",
            size=(0.2, 2.0, 0.5),
            pos=(6.0, 0.0, 0.5),
            group=GROUP_VEHICLE,
        )
    rng = np.random.default_rng(0)
    peds = [Pedestrian(name="pedestrian_0", rng=rng)]
    if occluder == "pedestrian":
        peds.append(Pedestrian(name="pedestrian_1", rng=rng))
    for p in peds:
        arena.attach(p)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    for p in peds:
        p.after_compile(physics, None)
        p.set_motion(Motion(Behaviour.STAND, MotionParams(seed=1), p.style), 0.0, blend=0.0)
    peds[0].place(physics, ped_xy, math.pi)
    if occluder == "pedestrian":
        peds[1].place(physics, (7.0, 0.0), math.pi)
    spec = cameras.CameraSpec("front_test", (0.0, 0.0, 1.5), fovy_deg=60.0, width=320, height=240)
    view = SkeletonView(peds, SkeletonViewConfig(views=(spec,)), use_model_cameras=False)
    return physics, peds, view


def test_clear_line_of_sight_sees_every_joint():
    physics, peds, view = _view_scene(None)
    obs = view.observe(physics, (0.0, 0.0, 0.0))
    assert obs.visible.shape == (1, 1, 25)
    assert obs.visible.all() and not obs.occluded.any()  # the body's own capsules never hide its joints
    np.testing.assert_allclose(obs.joints_world[0], peds[0].joint_positions(physics))
    assert np.all((obs.uv_norm >= 0) & (obs.uv_norm <= 1))


def test_box_between_camera_and_pedestrian_flags_occluded_joints():
    physics, peds, view = _view_scene("box")
    obs = view.observe(physics, (0.0, 0.0, 0.0))
    occ = obs.occluded[0, 0]
    z = obs.joints_world[0, :, 2]
    # rays from 1.5 m over a 1.0 m wall at 6 m reach the pedestrian at 12 m above ~0.5 m
    assert occ[JOINT_INDEX["ankle_left"]] and occ[JOINT_INDEX["foot_right"]] and occ[JOINT_INDEX["knee_left"]]
    assert not occ[JOINT_INDEX["head"]] and not occ[JOINT_INDEX["spine_shoulder"]]
    np.testing.assert_array_equal(occ, z < 0.5)
    np.testing.assert_array_equal(obs.visible[0, 0], ~occ)


def test_other_pedestrian_occludes_but_not_oneself():
    physics, peds, view = _view_scene("pedestrian")
    obs = view.observe(physics, (0.0, 0.0, 0.0))
    assert obs.occluded[0, 0].sum() >= 5  # the one behind is largely hidden
    assert not obs.occluded[1, 0].any()  # the one in front is not hidden by the one behind, nor itself


def test_joints_outside_the_image_are_not_visible():
    physics, peds, view = _view_scene(None, ped_xy=(2.0, 12.0))  # far off to the left of a 60 deg view
    obs = view.observe(physics, (0.0, 0.0, 0.0))
    assert not obs.in_image.any() and not obs.visible.any()
    # and from a bus turned towards it, everything is in view; ego coordinates follow the bus pose
    obs = view.observe(physics, (2.0, 0.0, math.pi / 2))
    assert obs.visible.all()
    e = obs.joints_ego[0, JOINT_INDEX["spine_base"]]
    assert abs(e[0] - 12.0) < 0.1 and abs(e[1]) < 0.1


def test_three_views_default_to_the_rig():
    names = [s.name for s in default_pedestrian_views()]
    assert names == list(cameras.PEDESTRIAN_VIEWS)
    with pytest.raises(ValueError, match="occluder_groups"):
        SkeletonViewConfig(occluder_groups=(1, 1, 0, 1, 0, 1))


# ----------------------------------------------------------------------------------------- dataset
@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory, full) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("skeletons")
    summary = generate_skeleton_dataset(out, samples=320 if full else 48, seed=11, subjects=40 if full else 6)
    return out, summary


def test_generator_writes_balanced_arrays_with_documented_shapes(small_dataset):
    out, summary = small_dataset
    assert sorted(p.name for p in out.iterdir()) == sorted([NPZ_NAME, META_NAME])  # no temp files left
    arrays, meta = load_skeleton_dataset(out)
    n = summary["samples"]
    assert arrays["joints3d"].shape == (n, 40, 25, 3)
    assert arrays["views2d"].shape == (n, 3, 40, 25, 2)
    assert arrays["visible"].shape == (n, 3, 40, 25)
    counts = np.bincount(arrays["label"], minlength=8)
    assert np.all(counts == n // 8) and meta["counts"]["per_class"] == counts.tolist()
    assert meta["classes"] == [b.name.lower() for b in Behaviour]
    assert hashlib.sha256((out / NPZ_NAME).read_bytes()).hexdigest() == meta["files"]["sha256"]
    # every class is seen from every view bucket (no class is identifiable by where it was staged)
    for c in range(8):
        assert set(arrays["view"][arrays["label"] == c]) == {0, 1, 2}
    # 2D: zero where not visible, inside [0, 1] where visible; each bucket is seen mostly by its camera
    vis = arrays["visible"]
    assert np.all(arrays["views2d"][~vis] == 0)
    assert np.all((arrays["views2d"][vis] >= 0) & (arrays["views2d"][vis] <= 1))
    per_cam = np.array([vis[arrays["view"] == b].mean(axis=(0, 2, 3)) for b in range(3)])
    assert np.all(np.argmax(per_cam, axis=1) == [0, 1, 2])
    assert 0.1 < vis.mean() < 0.6


def test_splits_are_disjoint_and_cover_everything(small_dataset):
    out, _ = small_dataset
    arrays, meta = load_skeleton_dataset(out)
    xs, xv = meta["splits"]["cross_subject"], meta["splits"]["cross_view"]
    assert not set(xs["train_subjects"]) & set(xs["test_subjects"])
    assert sorted(xs["train_subjects"] + xs["test_subjects"]) == list(range(meta["config"]["subjects"]))
    assert not set(xv["train_views"]) & set(xv["test_views"]) and xv["test_views"] == [1]
    for protocol in ("cross_subject", "cross_view"):
        train = split_indices(arrays, meta, protocol, "train")
        test = split_indices(arrays, meta, protocol, "test")
        assert not set(train) & set(test) and len(train) + len(test) == len(arrays["label"])
        assert len(test) > 0 and len(train) > 0
    with pytest.raises(ValueError, match="protocol"):
        split_indices(arrays, meta, "cross_age", "train")


def test_bone_lengths_constant_within_each_clean_sequence(tmp_path):
    generate_skeleton_dataset(tmp_path, samples=16, seed=2, subjects=2, noise=False)
    arrays, _ = load_skeleton_dataset(tmp_path)
    bl = bone_lengths(arrays["joints3d"].astype(np.float64))  # (N, T, 24)
    assert np.max(bl.max(axis=1) - bl.min(axis=1)) < 1e-3
    # and they are human: the two subjects' thighs are 0.35-0.55 m
    thigh = bl[..., [i for i, (c, p) in enumerate(BONES) if (c, p) == (13, 12)][0]]
    assert np.all((thigh > 0.35) & (thigh < 0.55))
    # frame 0 spine base at x = y = 0 (sequence frame), z above ground
    np.testing.assert_allclose(arrays["joints3d"][:, 0, 0, :2], 0.0, atol=1e-5)
    assert np.all(arrays["joints3d"][:, 0, 0, 2] > 0.7)


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    digests = []
    for name, seed in (("a", 4), ("b", 4), ("c", 5)):
        generate_skeleton_dataset(tmp_path / name, samples=16, seed=seed, subjects=2)
        digests.append(
            tuple(
                hashlib.sha256((tmp_path / name / f).read_bytes()).hexdigest() for f in (NPZ_NAME, META_NAME)
            )
        )
    assert digests[0] == digests[1]
    assert digests[0][0] != digests[2][0]


def test_noise_drops_joints_and_night_is_noisier(tmp_path):
    generate_skeleton_dataset(
        tmp_path / "clean", samples=16, seed=8, subjects=2, noise=False, night_fraction=0.5
    )
    generate_skeleton_dataset(
        tmp_path / "noisy", samples=16, seed=8, subjects=2, noise=True, night_fraction=0.5
    )
    clean, _ = load_skeleton_dataset(tmp_path / "clean")
    noisy, _ = load_skeleton_dataset(tmp_path / "noisy")
    np.testing.assert_array_equal(clean["label"], noisy["label"])
    assert noisy["visible"].sum() < clean["visible"].sum()  # dropout only ever removes joints
    assert not np.any(noisy["visible"] & ~clean["visible"])
    err = np.linalg.norm(noisy["joints3d"] - clean["joints3d"], axis=-1).mean(axis=(1, 2))
    night = noisy["lighting"] == 1
    assert night.any() and (~night).any() and err[night].mean() > err[~night].mean()


def test_generator_rejects_bad_config(tmp_path):
    with pytest.raises(ValueError, match="multiple of 8"):
        generate_skeleton_dataset(tmp_path, samples=20, seed=0)
    with pytest.raises(ValueError, match="cross_view_test"):
        SkeletonDatasetConfig(cross_view_test=(0, 1, 2))
    with pytest.raises(ValueError, match="night_fraction"):
        SkeletonDatasetConfig(night_fraction=1.5)
    assert not any(tmp_path.iterdir())
    design = balanced_design(64, 4)
    assert np.all(np.bincount(design[:, 0]) == 8) and np.all(np.bincount(design[:, 1]) == 16)


def test_main_parses_the_cli_arguments(tmp_path, capsys):
    assert (
        main(["--out", str(tmp_path), "--samples", "8", "--seed", "1", "--subjects", "2", "--frames", "12"])
        == 0
    )
    arrays, meta = load_skeleton_dataset(tmp_path)
    assert arrays["joints3d"].shape == (8, 12, 25, 3) and meta["config"]["seed"] == 1
    assert '"samples_per_s"' in capsys.readouterr().out


def test_observables_give_the_observation_arrays():
    physics, peds, view = _view_scene(None)
    obs = view.observables(lambda ph: np.array([0.0, 0.0, 0.0]))
    assert set(obs) == {"skeleton_joints_ego", "skeleton_uv", "skeleton_visible"}
    vis = obs["skeleton_visible"].observation_callable(physics)()
    uv = obs["skeleton_uv"].observation_callable(physics)()
    joints = obs["skeleton_joints_ego"].observation_callable(physics)()
    assert vis.shape == (1, 1, 25) and vis.all() and uv.shape == (1, 1, 25, 2) and joints.dtype == np.float32
    np.testing.assert_allclose(joints[0], peds[0].joint_positions(physics), atol=1e-5)
