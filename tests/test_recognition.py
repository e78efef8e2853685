"""HGNN-MSTF recogniser: hypergraph Laplacians, model shapes, training harness, intention."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from agents.recognition import hypergraph as hg
from agents.recognition.data import InputConfig, TensorSet, build_inputs
from agents.recognition.intent import Intention, combine, default_table
from agents.recognition.models import MODEL_NAMES, ModelConfig, build_model, stgcn_partitions
from agents.recognition.regions import Region, RegionMap
from agents.recognition.train import TrainConfig, load_bundle, train
from agents.recognition.window import window_arrays
from unicve_sim import skeleton
from unicve_sim.behaviours.motions import Behaviour

torch.set_num_threads(1)


# ------------------------------------------------------------------------------------------ Laplacian
def test_laplacian_matches_hand_computation():
    # vertices 0, 1, 2; hyperedge a = {0, 1} with weight 1, hyperedge b = {1, 2} with weight 2.
    # De = diag(2, 2); Dv = diag(1, 1 + 2, 2); H W De^-1 H^T = [[.5, .5, 0], [.5, 1.5, 1], [0, 1, 1]].
    h = torch.tensor([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    w = torch.tensor([1.0, 2.0])
    g = hg.hypergraph_laplacian(h, w)
    r3, r6 = 1 / math.sqrt(3), 1 / math.sqrt(6)
    expected = torch.tensor([[0.5, 0.5 * r3, 0.0], [0.5 * r3, 0.5, r6], [0.0, r6, 0.5]])
    torch.testing.assert_close(g, expected)
    # vertex 2 unobserved: b keeps only vertex 1 (De = 1), vertex 2 drops out (its inverse degree is 0)
    gm = hg.hypergraph_laplacian(h * torch.tensor([1.0, 1.0, 0.0])[:, None], w)
    expected_m = torch.tensor([[0.5, 0.5 * r3, 0.0], [0.5 * r3, 2.5 / 3, 0.0], [0.0, 0.0, 0.0]])
    torch.testing.assert_close(gm, expected_m)


def test_masked_apply_equals_explicit_laplacian_and_batches():
    sh = hg.SpatialHypergraph(hg.adjacent_joint_incidence())
    with torch.no_grad():
        sh.weights.raw.copy_(torch.linspace(-1.0, 2.0, sh.weights.raw.numel()))
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(2, 3, 4, 25, 5, generator=gen)
    mask = (torch.rand(2, 3, 4, 25, generator=gen) > 0.3).float()
    torch.testing.assert_close(sh.apply(x, mask), sh(mask) @ x)
    torch.testing.assert_close(sh.apply(x), sh() @ x)
    # batched over frames = one frame at a time
    torch.testing.assert_close(sh(mask)[1, 2, 3], sh(mask[1, 2, 3]))


def test_limb_and_temporal_incidences():
    h = hg.limb_part_incidence()
    assert h.shape == (25, 5) and np.all(h.sum(axis=1) == 1)
    g = hg.hypergraph_laplacian(torch.as_tensor(h)).numpy()
    part = {j: m for m, name in enumerate(hg.PART_NAMES) for j in skeleton.PARTS[name]}
    for v in range(25):  # unit weights: G[v, u] = 1 / |part| inside a part, 0 across parts
        for u in range(25):
            want = 1.0 / len(skeleton.PARTS[hg.PART_NAMES[part[v]]]) if part[v] == part[u] else 0.0
            assert g[v, u] == pytest.approx(want, abs=1e-6)
    adj = hg.adjacent_joint_incidence()
    assert adj[skeleton.CENTER].sum() == 1 + sum(skeleton.CENTER in b for b in skeleton.BONES)
    t = hg.temporal_incidence(5, 3)
    assert t.T.tolist() == [[1, 1, 0, 0, 0], [1, 1, 1, 0, 0], [0, 1, 1, 1, 0], [0, 0, 1, 1, 1], [0, 0, 0, 1, 1]]
    with pytest.raises(ValueError, match="odd"):
        hg.temporal_incidence(5, 4)
    with pytest.raises(ValueError, match="vertex 30"):
        hg.incidence_from_groups([[0, 30]], 25)


def test_stgcn_partitions_follow_bones():
    a = stgcn_partitions()
    assert a.shape == (3, 25, 25) and np.allclose(a[0], np.eye(25))
    for k in (1, 2):
        rows = a[k].sum(axis=1)
        assert np.allclose(rows[rows > 0], 1.0)  # each receiving joint averages its senders
    child, parent = skeleton.BONES[0]
    assert a[1, parent, child] > 0 and a[2, child, parent] > 0


# ------------------------------------------------------------------------------------------------ data
def _synthetic(n=4, t=40, seed=0):
    rng = np.random.default_rng(seed)
    j3 = rng.normal(0.0, 0.3, (n, t, 25, 3)).astype(np.float32)
    uv = rng.uniform(0.2, 0.8, (n, 3, t, 25, 2)).astype(np.float32)
    vis = rng.random((n, 3, t, 25)) > 0.4
    uv[~vis] = 0.0
    return j3, uv, vis


def test_build_inputs_channels_masks_and_scale_invariance():
    j3, uv, vis = _synthetic()
    x, m = build_inputs(j3, uv, vis)
    assert x.shape == (4, 7, 4, 40, 25) and m.shape == (4, 4, 40, 25)
    assert np.array_equal(m[:, :3], vis.astype(np.float32))
    assert np.array_equal(m[:, 3], vis.any(axis=1).astype(np.float32))  # 3D needs a camera to see the joint
    assert np.all(x[:, :, :, :, :][np.broadcast_to(m[:, None] == 0, x.shape)] == 0)  # unobserved entries are 0
    assert np.all(x[:, 3:6, :, :, skeleton.CENTER] == 0)  # the centre joint has no bone
    assert np.all(x[:, 2, :3] == 0)  # 2D views have no z
    # a camera closer to the subject (image scaled about the skeleton) gives the same 2D features
    centre = np.array([0.5, 0.5])
    uv2 = np.where(vis[..., None], centre + 1.5 * (uv - centre), 0.0).astype(np.float32)
    x2, _ = build_inputs(j3, uv2, vis)
    np.testing.assert_allclose(x2[:, :, :3], x[:, :, :3], atol=1e-5)
    with pytest.raises(ValueError, match="joints3d"):
        build_inputs(j3[:, :, :20], uv, vis)
    with pytest.raises(ValueError, match="stream"):
        InputConfig(stream="depth")


def test_window_is_in_the_first_frame_bus_frame():
    rng = np.random.default_rng(1)
    local = rng.normal(0.0, 0.3, (10, 25, 3))
    local[:, :, 2] += 1.0
    yaw, shift = 0.7, np.array([12.0, -4.0, 0.0])
    c, s = math.cos(yaw), math.sin(yaw)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    world = local @ r.T + shift
    tf = np.eye(4)
    tf[:3, :3], tf[:3, 3] = r, shift
    uv = rng.uniform(0, 1, (3, 10, 25, 2))
    uv[0, 0, 0] = np.nan  # behind the camera
    vis = rng.random((3, 10, 25)) > 0.5
    vis[0, 0, 0] = False
    j3, uv_out, vis_out = window_arrays(world, uv, vis, tf)
    want = local - np.array([local[0, 0, 0], local[0, 0, 1], 0.0])
    np.testing.assert_allclose(j3, want, atol=1e-5)
    assert np.all(uv_out[~vis_out] == 0) and np.all(np.isfinite(uv_out))


def test_skeleton_history_pads_and_windows_live_frames():
    from types import SimpleNamespace

    from agents.recognition.window import SkeletonHistory

    hist = SkeletonHistory(frames=6)
    with pytest.raises(ValueError, match="no skeleton frames"):
        hist.windows()
    rng = np.random.default_rng(2)
    for k in range(4):  # two pedestrians walking east, the bus parked at (5, 0) facing north
        jw = rng.normal(0.0, 0.01, (2, 25, 3)) + np.array([[10.0 + 0.1 * k, 0.0, 1.0], [20.0 + 0.1 * k, 3.0, 1.0]])[:, None]
        obs = SimpleNamespace(joints_world=jw, uv_norm=rng.uniform(0, 1, (2, 3, 25, 2)),
                              visible=rng.random((2, 3, 25)) > 0.5)
        tf = np.eye(4)
        tf[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
        tf[:3, 3] = (5.0, 0.0, 0.0)
        hist.push(obs, tf)
    j3, uv, vis, xy = hist.windows()
    assert j3.shape == (2, 6, 25, 3) and uv.shape == (2, 3, 6, 25, 2) and vis.shape == (2, 3, 6, 25)
    np.testing.assert_allclose(j3[:, 0], j3[:, 2])  # padded at the front with the oldest frame
    np.testing.assert_allclose(j3[:, 0, 0, :2], 0.0, atol=1e-6)  # spine base of the first frame at the origin
    assert j3[0, -1, 0, 1] < -0.25  # walking east = to the bus's right (-y) in its frame
    np.testing.assert_allclose(xy[1], obs.joints_world[1, 0, :2])
    with pytest.raises(ValueError, match="pedestrian count"):
        hist.push(SimpleNamespace(joints_world=jw[:1], uv_norm=obs.uv_norm[:1], visible=obs.visible[:1]), tf)


# ---------------------------------------------------------------------------------------------- models
def test_every_model_maps_inputs_to_class_logits():
    x = torch.randn(2, 7, 4, 40, 25)
    m = (torch.rand(2, 4, 40, 25) > 0.3).float()
    for name in MODEL_NAMES:
        model = build_model(ModelConfig(name=name, width=8)).eval()
        out = model(x, m)
        assert out.shape == (2, 8) and torch.all(torch.isfinite(out)), name
    full = build_model(ModelConfig(name="hgnn_mstf", width=8)).eval()
    f = full.features(x, m)  # eq. 14: (P x I) + (N x I) + ((N + P) x I) vertices, N = 5 frames after pooling
    assert f.shape == (2, 4 * 25 + 5 * 25 + (5 + 4) * 25, 16)
    with pytest.raises(ValueError, match="unknown model"):
        ModelConfig(name="transformer")
    with pytest.raises(ValueError, match="strides"):
        ModelConfig(num_frames=30, strides=(2, 2, 2))


def test_fast_inference_path_gives_the_training_graph_logits():
    # inference folds the batch norms into the linear maps and caches the Laplacians: same logits
    from agents.recognition.models import weighted_mean

    torch.manual_seed(0)
    model = build_model(ModelConfig(name="hgnn_mstf", width=8)).eval()
    for mod in model.modules():  # non-trivial running statistics
        if isinstance(mod, torch.nn.BatchNorm1d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
    x = torch.randn(3, 7, 4, 40, 25)
    mask = (torch.rand(3, 4, 40, 25) > 0.3).float()
    mask[:, 1] = 0.0  # nobody is seen in view 1
    x = x * mask[:, None]
    with torch.enable_grad():  # the plain path: batch norm as such, vertices formed (eq. 14)
        ref = model.fc(torch.cat([weighted_mean(f, n) for f, n in model.branch_vertices(x, mask).values()], 1))
    with torch.inference_mode():
        fast = model(x, mask)
    torch.testing.assert_close(fast, ref.detach(), atol=1e-5, rtol=1e-5)


def test_traced_recogniser_matches_the_eager_model():
    from agents.recognition.inference import TracedRecogniser

    torch.manual_seed(1)
    model = build_model(ModelConfig(name="hgnn_mstf", width=8)).eval()
    fast = TracedRecogniser(model)
    x = torch.randn(2, 7, 4, 40, 25)
    for seen in ((1, 0, 0, 1), (1, 1, 1, 1), (0, 0, 1, 0)):
        mask = (torch.rand(2, 4, 40, 25) > 0.3).float() * torch.tensor(seen, dtype=torch.float32)[None, :, None, None]
        with torch.inference_mode():
            want = model(x * mask[:, None], mask)
        torch.testing.assert_close(fast(x * mask[:, None], mask), want, atol=1e-5, rtol=1e-5)
    assert len(fast._graphs) == 3 and fast.traced  # one graph per set of views seen
    fast(x * mask[:, None], mask)
    assert len(fast._graphs) == 3
    # as many sequences seen in each view, split otherwise between the sequences: the same graph, right
    mask = (torch.rand(2, 4, 40, 25) > 0.3).float()
    for views in (((1, 0, 0, 1), (0, 1, 0, 1)), ((0, 1, 0, 1), (1, 0, 0, 1))):
        m = mask * torch.tensor(views, dtype=torch.float32)[:, :, None, None]
        with torch.inference_mode():
            want = model(x * m[:, None], m)
        torch.testing.assert_close(fast(x * m[:, None], m), want, atol=1e-5, rtol=1e-5)
    assert len(fast._graphs) == 4


def test_a_sequence_logits_do_not_depend_on_the_batch_it_is_in():
    # the (sequence, view) pairs are packed by view across the batch; each sequence reads out its own
    torch.manual_seed(2)
    model = build_model(ModelConfig(name="hgnn_mstf", width=8)).eval()
    for mod in model.modules():
        if isinstance(mod, torch.nn.BatchNorm1d):
            mod.running_mean.uniform_(-0.5, 0.5)
    x = torch.randn(5, 7, 4, 40, 25)
    views = torch.tensor([[1, 0, 0, 1], [0, 1, 1, 1], [0, 0, 0, 0], [1, 1, 1, 1], [0, 0, 1, 0]], dtype=torch.float32)
    mask = (torch.rand(5, 4, 40, 25) > 0.3).float() * views[:, :, None, None]
    x = x * mask[:, None]
    with torch.inference_mode():
        batch = model(x, mask)
        alone = torch.cat([model(x[i:i + 1], mask[i:i + 1]) for i in range(5)])
    torch.testing.assert_close(batch, alone, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(batch[2], model.fc.bias.detach())  # nothing seen: the empty read-out


def test_unobserved_joints_do_not_leak_through_the_spatial_hypergraph():
    conv = build_model(ModelConfig(name="hgnn_spa", width=8)).branches["spatial"].spatial[0]
    x = torch.randn(1, 1, 1, 25, 8)
    mask = torch.ones(1, 1, 1, 25)
    mask[..., 7] = 0.0
    conv.eval()
    a = conv.limb.apply(x, mask)
    x2 = x.clone()
    x2[..., 7, :] += 100.0  # whatever an unobserved joint carries
    b = conv.limb.apply(x2, mask)
    torch.testing.assert_close(a, b)


def _tiny_set(n=16, t=8, seed=0) -> TensorSet:
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 7, 4, t, 25, generator=gen)
    mask = (torch.rand(n, 4, t, 25, generator=gen) > 0.2).float()
    y = torch.arange(n) % 8
    return TensorSet(x * mask[:, None], mask, y, np.arange(n))


def test_hgnn_mstf_overfits_a_tiny_batch():
    data = _tiny_set(n=8)  # one sequence per class, random features: only memorising fits them
    cfg = ModelConfig(name="hgnn_mstf", num_frames=8, width=8, dropout=0.0)
    res = train(data, data, cfg, TrainConfig(epochs=40, batch_size=8, lr=0.1, warmup_epochs=1), progress=False)
    assert res.history[0]["train_loss"] > 1.5
    assert res.history[-1]["train_loss"] < 0.2
    assert res.test_accuracy == 1.0


def test_resumed_run_equals_uninterrupted_run(tmp_path):
    data = _tiny_set(n=24, seed=3)
    cfg = ModelConfig(name="hgnn_mstf", num_frames=8, width=8)  # dropout on: torch's RNG must be restored too
    tcfg = TrainConfig(epochs=3, batch_size=8, seed=5)
    full = train(data, data, cfg, tcfg, tmp_path / "a", progress=False, classes=[b.name.lower() for b in Behaviour])
    part = train(data, data, cfg, tcfg, tmp_path / "b", progress=False, stop_after_epochs=1)
    assert len(part.history) == 1 and not (tmp_path / "b" / "model.pt").exists()
    rest = train(data, data, cfg, tcfg, tmp_path / "b", progress=False, classes=[b.name.lower() for b in Behaviour])
    for k, v in full.model.state_dict().items():
        assert torch.equal(v, rest.model.state_dict()[k]), k
    assert [h["train_loss"] for h in full.history] == [h["train_loss"] for h in rest.history]
    assert (tmp_path / "b" / "log.csv").read_text().count("\n") == 4
    _, icfg, bundle = load_bundle(tmp_path / "b" / "model.pt")
    assert icfg == InputConfig() and bundle["classes"][3] == "wave_hail"
    with pytest.raises(ValueError, match="other settings"):
        train(data, data, cfg, TrainConfig(epochs=4, batch_size=8, seed=5), tmp_path / "b", progress=False)


# ------------------------------------------------------------------------------------------- intention
def test_intention_combines_action_and_region():
    onehot = np.eye(8)
    stop, crosswalk, sidewalk = (np.eye(5)[r][None] for r in (Region.BUS_STOP, Region.CROSSWALK, Region.SIDEWALK))
    for wave in (Behaviour.WAVE_HAIL, Behaviour.WAVE_YIELD):
        assert combine(onehot[wave][None], stop).most_likely[0] == Intention.PICKUP_REQUEST
        assert combine(onehot[wave][None], crosswalk).most_likely[0] == Intention.YIELD_REQUEST
    assert combine(onehot[Behaviour.PHONE][None], stop).most_likely[0] == Intention.NONE
    # mu(hail) = 0.9, mu(stand) = 0.1; mu(stop) = 0.8, mu(sidewalk) = 0.2:
    # pickup = 0.9 * 0.8 * 1 + 0.9 * 0.2 * 0.5 = 0.81; none = 0.9 * 0.2 * 0.5 + 0.1 = 0.19
    a = np.zeros((1, 8))
    a[0, Behaviour.WAVE_HAIL], a[0, Behaviour.STAND] = 0.9, 0.1
    r = 0.8 * stop + 0.2 * sidewalk
    est = combine(a, r)
    np.testing.assert_allclose(est.intention[0], [0.81, 0.0, 0.19])
    assert est.joint[0, Behaviour.WAVE_HAIL, Region.BUS_STOP] == pytest.approx(0.72)
    assert np.allclose(default_table().sum(-1), 1.0)
    with pytest.raises(ValueError, match="probability"):
        combine(np.full((1, 8), 0.5), stop)


def test_region_map_of_the_town():
    from unicve_sim.road import build_town

    net = build_town()
    rm = RegionMap(net)
    platform = net.bus_stops["stop_west"].platform.mean(axis=0)
    cw = net.crosswalks["cw_blvd"].centre
    lane = net.lane("west/f0").path.to_world(100.0, 0.0)
    road = net.roads["west"]
    sidewalk = road.reference.to_world(100.0, -(road.half_width_right + 1.5))
    labels = rm.label(np.stack([platform, cw, lane, sidewalk, [1000.0, 1000.0]]))
    assert labels.tolist() == [Region.BUS_STOP, Region.CROSSWALK, Region.ROAD, Region.SIDEWALK, Region.OTHER]
    p = rm.probabilities(np.stack([platform, cw]), sigma=0.3)
    assert np.allclose(p.sum(1), 1.0) and p[0, Region.BUS_STOP] == 1.0 and p[1, Region.CROSSWALK] == 1.0
    corners = net.bus_stops["stop_west"].platform
    mid = corners[[0, 3]].mean(axis=0)  # middle of one end of the platform
    out = (mid - platform) / np.linalg.norm(mid - platform)
    assert rm.label(mid + 0.5 * out) == Region.BUS_STOP  # beside the platform, within the stop margin
    assert rm.label(mid + (rm.stop_margin + 0.5) * out) != Region.BUS_STOP
    pe = rm.probabilities((mid + rm.stop_margin * out)[None], sigma=0.5)[0]  # on the stop's edge: split
    assert 0.2 < pe[Region.BUS_STOP] < 0.8
    with pytest.raises(ValueError, match="finite"):
        rm.label(np.array([[np.nan, 0.0]]))


def test_shipped_checkpoint_recognises_and_reads_intention(tmp_path):
    from agents.recognition.cli import main
    from agents.recognition.intent import PedestrianIntent, default_checkpoint
    from unicve_sim.datasets.skeletons import generate_skeleton_dataset

    assert default_checkpoint().is_file() and default_checkpoint().stat().st_size < 5_000_000
    generate_skeleton_dataset(tmp_path / "d", samples=16, seed=123, subjects=4)
    assert main(["eval", "--data", str(tmp_path / "d"), "--json", str(tmp_path / "r.json")]) == 0
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["samples"] == 16 and np.array(r["confusion"]).sum() == 16 and 0.0 <= r["accuracy"] <= 1.0
    from agents.recognition.data import load_dataset

    arrays, _ = load_dataset(tmp_path / "d")
    pi = PedestrianIntent()
    platform = pi.regions.net.bus_stops["stop_west"].platform.mean(axis=0)
    est = pi.infer(arrays["joints3d"][:2], arrays["views2d"][:2], arrays["visible"][:2], np.stack([platform] * 2))
    assert est.intention.shape == (2, 3) and np.allclose(est.intention.sum(1), 1.0)
    assert np.allclose(est.region[:, Region.BUS_STOP], 1.0)
    # loose bound (shared CPUs); docs/recognition/results.md gives the measured time
    assert pi.timing(arrays["joints3d"][0], arrays["views2d"][0], arrays["visible"][0], platform[None], 5) < 0.5


# ------------------------------------------------------------------------------- fast layers and protocol
def _explicit_laplacians(graph, mask):
    """Per-frame Laplacians (..., V, V) formed explicitly from the masked incidence (eqs. 8, 10)."""
    return hg.hypergraph_laplacian(graph.incidence * mask.unsqueeze(-1), graph.weights())


def test_channel_first_spatial_conv_equals_explicit_per_frame_laplacians():
    from agents.recognition.models import SpatialHypergraphConv

    torch.manual_seed(0)
    for masked in (True, False):
        conv = SpatialHypergraphConv(6, 5, masked=masked, attention=False).eval()
        with torch.no_grad():
            conv.limb.weights.raw.uniform_(-1.0, 1.0)
            conv.adjacent.weights.raw.uniform_(-1.0, 1.0)
            conv.theta.bn.bn.running_mean.uniform_(-0.5, 0.5)
        x = torch.randn(2, 3, 4, 25, 6)  # channel-last (B, P, T, V, C)
        mask = (torch.rand(2, 3, 4, 25) > 0.5).float()
        with torch.no_grad():
            full = torch.ones_like(mask)
            gl = _explicit_laplacians(conv.limb, mask if masked else full)
            gj = _explicit_laplacians(conv.adjacent, mask if masked else full)
            want = torch.relu(conv.theta(torch.cat([x, gl @ x, gj @ x], -1)) + conv.res(x))
            got = conv(x.permute(4, 1, 2, 0, 3).contiguous(), mask.permute(1, 2, 0, 3).contiguous())
        torch.testing.assert_close(got.permute(3, 1, 2, 4, 0), want, atol=1e-5, rtol=1e-5)


def test_channel_first_temporal_conv_equals_explicit_laplacians():
    from agents.recognition.models import TemporalHypergraphConv

    torch.manual_seed(1)
    conv = TemporalHypergraphConv(4, 6, num_frames=8, num_views=3, windows=(3, 5)).eval()
    with torch.no_grad():
        for g in conv.graphs:
            g.weights.raw.uniform_(-1.0, 1.0)
    x = torch.randn(2, 3, 8, 25, 4)
    with torch.no_grad():
        terms = [x] + [torch.einsum("pts,bpsvc->bptvc", g(), x) for g in conv.graphs]
        want = torch.relu(conv.theta(torch.cat(terms, -1)) + conv.res(x))
        # the layers' layout: (C, T, R, V) with R the (sequence, view) pairs grouped by view
        packed = x.permute(4, 2, 1, 0, 3).reshape(4, 8, 3 * 2, 25).contiguous()
        got = conv(packed, [(p, 2 * p, 2 * p + 2) for p in range(3)])
    torch.testing.assert_close(got.reshape(6, 8, 3, 2, 25).permute(3, 2, 1, 4, 0), want, atol=1e-5, rtol=1e-5)
    with torch.no_grad():  # a pair's rows are its own: dropping view 1's pairs leaves the others as they were
        part = conv(packed[:, :, [0, 1, 4, 5]].contiguous(), [(0, 0, 2), (2, 2, 4)])
    torch.testing.assert_close(part, got[:, :, [0, 1, 4, 5]], atol=1e-5, rtol=1e-5)


def test_view_grouped_batches_cover_every_row_once():
    from agents.recognition.train import epoch_batches

    rng = np.random.default_rng(0)
    groups = rng.integers(0, 3, size=50)
    order = rng.permutation(50)
    batches = epoch_batches(order, 8, groups, np.random.default_rng(1))
    assert sorted(np.concatenate(batches).tolist()) == list(range(50))
    assert all(len(set(groups[b].tolist())) == 1 and len(b) <= 8 for b in batches)
    again = epoch_batches(rng.permutation(50), 8, groups, np.random.default_rng(2))
    assert len(again) == len(batches) == sum(-(-int((groups == g).sum()) // 8) for g in range(3))
    assert [b.tolist() for b in epoch_batches(order, 8)][0] == order[:8].tolist()
    with pytest.raises(ValueError, match="generator"):
        epoch_batches(order, 8, groups)


def test_training_on_a_subset_of_views_updates_only_their_input_statistics():
    model = build_model(ModelConfig(name="hgnn_mstf", num_frames=8, width=8)).train()
    x = torch.randn(4, 7, 4, 8, 25)
    mask = (torch.rand(4, 4, 8, 25) > 0.3).float()
    mask[:, 0] = 0.0  # nobody in view 0
    before = model.embed.norm.norm.running_mean.clone()
    model(x * mask[:, None], mask).sum().backward()
    after = model.embed.norm.norm.running_mean.reshape(4, -1)
    assert torch.equal(after[0], before.reshape(4, -1)[0])
    assert not torch.equal(after[1:], before.reshape(4, -1)[1:])


def test_early_stopping_keeps_the_best_validation_epoch(tmp_path):
    data = _tiny_set(n=16, seed=4)
    val = _tiny_set(n=8, seed=5)
    cfg = ModelConfig(name="mlp", num_frames=8, width=8, mlp_hidden=16)
    tcfg = TrainConfig(epochs=30, batch_size=8, lr=0.05, patience=2, group_by_views=True)
    res = train(data, None, cfg, tcfg, tmp_path / "r", progress=False, val_set=val)
    vals = [h["val_acc"] for h in res.history]
    assert res.best_val_accuracy == max(vals) and vals[res.best_epoch - 1] == max(vals)
    assert len(res.history) == len(vals) and len(vals) - res.best_epoch == 2 < 30 - res.best_epoch
    from agents.recognition.train import accuracy

    assert accuracy(res.model, val) == pytest.approx(res.best_val_accuracy)
    _, _, bundle = load_bundle(tmp_path / "r" / "model.pt")
    assert bundle["best_epoch"] == res.best_epoch


def test_validation_subjects_come_from_the_training_subjects():
    from agents.recognition.experiments import validation_rows

    arrays = {"subject": np.repeat(np.arange(10), 3)}
    train_rows = np.flatnonzero(arrays["subject"] % 2 == 0)  # subjects 0, 2, 4, 6, 8
    fit, val = validation_rows(arrays, train_rows, 2)
    assert set(arrays["subject"][val]) == {2, 6} and set(arrays["subject"][fit]) == {0, 4, 8}
    assert len(fit) + len(val) == len(train_rows)


def test_quick_experiments_write_the_table_with_visibility_and_size_curves(tmp_path):
    import dataclasses
    import json

    from agents.recognition.experiments import ExperimentConfig, run_experiments

    cfg = dataclasses.replace(ExperimentConfig.quick(), models=("hgnn_mstf", "mlp"), size_models=("mlp",),
                              protocols=("cross_subject",), seeds=(0,))
    res = run_experiments(cfg, out_dir=tmp_path / "out", docs_dir=tmp_path / "docs", progress=False, intention=False)
    vis = res["visibility"]["protocols"]["cross_subject"]
    assert sum(vis["counts"]) == res["table"]["cross_subject"]["mlp"]["test_rows"]
    assert set(vis["accuracy"]) == {"hgnn_mstf", "mlp"} and all(0 <= a <= 1 for a in vis["accuracy"]["mlp"])
    assert [(t["size"], t["model"]) for t in res["sizes"]["table"]] == [(24, "mlp"), (48, "mlp")]
    assert [t["train_rows"] for t in res["sizes"]["table"]] == [24, 48]
    md = (tmp_path / "docs" / "results.md").read_text()
    assert "## Accuracy against visibility" in md and "## Accuracy against training-set size" in md
    assert (tmp_path / "docs" / "curves" / "sizes.png").stat().st_size > 0
    assert "test_correct" not in json.dumps(json.loads((tmp_path / "docs" / "results.json").read_text())["runs"])
    again = run_experiments(cfg, out_dir=tmp_path / "out", docs_dir=tmp_path / "docs2", progress=False, intention=False)
    assert again["runs_trained_in_this_invocation"] == 0  # every run, size-curve runs too, read back
    assert again["sizes"]["table"] == res["sizes"]["table"]
    with pytest.raises(ValueError, match="size_models"):
        ExperimentConfig(models=("mlp",), size_models=("stgcn",), view_ablations=())
    with pytest.raises(ValueError, match="view_ablations"):
        ExperimentConfig(models=("mlp",), size_models=())
