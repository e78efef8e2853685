"""JTPWM: windows, baselines, a tiny model's loss falls, checkpoints, and eval writes every metric."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from agents.data.collect import CollectConfig, collect
from agents.world_model.baselines import ctrv_rollout
from agents.world_model.data import HORIZON, WindowConfig, gather_windows, split_by_seed, window_starts
from agents.world_model.metrics import KS
from agents.world_model.model import JTPWM, ModelConfig, cv_rollout, loss_fn, scene_nll
from agents.world_model.train import TrainConfig, load_checkpoint, train

TINY = ModelConfig(d_model=16, layers=1, heads=2, modes=3)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("wm")
    # seeds 3 and 4: 4 is the validation episode (seed % 5 == 4)
    collect(CollectConfig("car_following", episodes=2, seed=3, max_steps=70, reward=False, action_noise=0.05),
            root / "cf", progress=False)
    return root


def test_windows_are_consecutive_and_in_the_bus_frame(data_dir):
    from agents.data.store import load_dataset

    ds = load_dataset(data_dir / "cf")
    rows = window_starts(ds.transitions)
    assert len(rows) == 2 * (70 - 9 - 30)  # 10 history + 30 future rows inside each 70-step episode
    tr, va = split_by_seed(ds.transitions, rows)
    assert set(ds.transitions["episode_seed"][va].tolist()) == {4} and set(ds.transitions["episode_seed"][tr].tolist()) == {3}
    b = gather_windows(ds.transitions, ds.map, rows[:4], WindowConfig(agents=4, map_tokens=8))
    assert torch.allclose(b["hist"][:, 0, -1, :2], torch.zeros(4, 2), atol=1e-4)  # the bus at the origin at t
    assert torch.allclose(b["hist"][:, 0, -1, 2], torch.ones(4), atol=1e-5)  # heading along +x
    assert bool(b["valid"][:, 0].all()) and b["fut"].shape == (4, 4, HORIZON, 2)
    # the bus's future is the rows after t: its first point is ahead of it when it drives forward
    assert bool((b["plan"][:, -1, 0] > b["plan"][:, 0, 0]).all())


def test_cv_and_ctrv_agree_without_turning():
    hist = torch.zeros(1, 1, 10, 7)
    hist[..., 2] = 1.0
    hist[..., 4] = 5.0  # 5 m/s along x
    cv = cv_rollout(hist)
    ctrv = ctrv_rollout(hist, torch.zeros(1, 1))
    assert torch.allclose(cv, ctrv, atol=1e-5) and math.isclose(float(cv[0, 0, -1, 0]), 15.0, rel_tol=1e-5)
    turn = ctrv_rollout(hist, torch.full((1, 1), 0.5))
    assert float(turn[0, 0, -1, 1]) > 1.0  # turning left (counter-clockwise) moves +y


def test_nll_prefers_the_right_mode():
    fut = torch.zeros(1, 1, HORIZON, 2)
    mask = torch.ones(1, 1, HORIZON, dtype=torch.bool)
    loc = torch.stack([torch.zeros(1, HORIZON, 2), torch.ones(1, HORIZON, 2)])[None]  # mode 0 right
    scale = torch.full_like(loc, 0.5)
    good, _ = scene_nll(loc, scale, torch.tensor([[2.0, -2.0]]), fut, mask)
    bad, _ = scene_nll(loc, scale, torch.tensor([[-2.0, 2.0]]), fut, mask)
    assert float(good) < float(bad)


def test_tiny_model_loss_falls_and_eval_writes_every_metric(data_dir, tmp_path):
    from agents.world_model.cli import main

    ck = tmp_path / "tiny.pt"
    res = train([data_dir / "cf"], ck, TINY, TrainConfig(steps=60, batch_size=16, lr=3e-3, eval_interval=20,
                                                         val_windows=64, windows=WindowConfig(agents=4, map_tokens=8)),
                progress=False)
    h = res["history"]
    assert h[-1]["train_nll"] < h[0]["train_nll"] and h[-1]["val_nll"] < h[0]["val_nll"]
    model, meta = load_checkpoint(ck)  # weights_only=True inside
    assert meta["model_config"]["d_model"] == 16 and set(meta["baseline_scales"]) == {"cv", "ctrv"}
    out = tmp_path / "eval.json"
    assert main(["eval", "--checkpoint", str(ck), "--data", str(data_dir / "cf"), "--json", str(out),
                 "--plot", str(tmp_path / "rel.png"), "--stride", "3"]) == 0
    r = json.loads(out.read_text())
    names = [f"{kind}_{m}_{k}" for kind in ("marginal", "joint") for m in ("minADE", "minFDE", "miss_rate") for k in KS]
    for who in (r["models"]["tiny"]["all"], r["models"]["tiny"]["others_plan"], r["baselines"]["cv"]["all"],
                r["baselines"]["ctrv"]["others"]):
        for name in names + ["nll"]:
            assert np.isfinite(who["all"][name]), name
        assert "car_following" in who
    assert r["models"]["tiny"]["all"]["reliability"]["bins"] and (tmp_path / "rel.png").stat().st_size > 1000
    assert r["inference"]["batch"] == 64 and r["inference"]["median_ms"] > 0


def test_eval_records_fresh_episodes(data_dir, tmp_path):
    from agents.world_model.cli import main

    ck = tmp_path / "t.pt"
    train([data_dir / "cf"], ck, TINY, TrainConfig(steps=2, batch_size=4, eval_interval=1, val_windows=8,
                                                   windows=WindowConfig(agents=4, map_tokens=8)), progress=False)
    out = tmp_path / "fresh.json"
    assert main(["eval", "--checkpoint", str(ck), "--task", "car_following", "--seed", "12345", "--episodes", "1",
                 "--max-steps", "45", "--json", str(out), "--no-progress"]) == 0
    r = json.loads(out.read_text())
    assert r["data"][0]["episode_seeds"] == [12345] and r["windows"] > 0


def test_bad_inputs():
    with pytest.raises(ValueError, match="heads"):
        ModelConfig(d_model=30, heads=4)
    with pytest.raises(ValueError, match="agents"):
        WindowConfig(agents=1)
    with pytest.raises(ValueError, match="does not exist"):
        load_checkpoint("/nonexistent/x.pt")


def test_plan_changes_the_prediction_of_others(data_dir):
    from agents.data.store import load_dataset

    ds = load_dataset(data_dir / "cf")
    b = gather_windows(ds.transitions, ds.map, window_starts(ds.transitions)[:4], WindowConfig(agents=4, map_tokens=8))
    with torch.random.fork_rng():
        torch.manual_seed(0)
        m = JTPWM(TINY)
    for p in m.loc_head.parameters():
        torch.nn.init.normal_(p, std=0.1)
    a, _ = m.predict(b, False)
    c, _ = m.predict(b, True)
    assert not torch.allclose(a[:, :, 1:], c[:, :, 1:])
    assert torch.isfinite(loss_fn(m, b, torch.tensor([True, False, True, False])))


def test_plot_draws_chosen_steps(data_dir, tmp_path):
    from agents.world_model.cli import main

    ck = tmp_path / "p.pt"
    train([data_dir / "cf"], ck, TINY, TrainConfig(steps=2, batch_size=4, eval_interval=1, val_windows=8,
                                                   windows=WindowConfig(agents=4, map_tokens=8)), progress=False)
    assert main(["plot", "--checkpoint", str(ck), "--task", "car_following", "--seed", "3", "--steps", "12",
                 "--out", str(tmp_path / "png"), "--no-progress"]) == 0
    png = tmp_path / "png" / "car_following_seed3_step12.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="step 5 "):
        main(["plot", "--checkpoint", str(ck), "--task", "car_following", "--seed", "3", "--steps", "5",
              "--out", str(tmp_path / "png"), "--no-progress"])


def test_results_table_from_two_checkpoints(data_dir, tmp_path):
    from agents.data.store import load_dataset
    from agents.world_model.evaluate import evaluate_checkpoints
    from agents.world_model.experiments import results_markdown

    cks = []
    for s in (0, 1):
        ck = tmp_path / f"s{s}.pt"
        train([data_dir / "cf"], ck, TINY, TrainConfig(steps=2, batch_size=4, eval_interval=1, val_windows=8, seed=s,
                                                       windows=WindowConfig(agents=4, map_tokens=8)), progress=False)
        cks.append(ck)
    res = evaluate_checkpoints(cks, load_dataset(data_dir / "cf"), stride=4)
    agg = res["aggregate"]["all"]["all"]["joint_minFDE_6"]
    per = [res["models"][f"s{s}"]["all"]["all"]["joint_minFDE_6"] for s in (0, 1)]
    assert math.isclose(agg["mean"], float(np.mean(per)), rel_tol=1e-9) and agg["std"] > 0  # two different seeds
    info = [{"seed": s, "train_wall_s": 1.0, "steps": 2, "best": {"val_nll": 0.0, "step": 1}, "train_windows": 1,
             "val_windows": 1} for s in (0, 1)]
    md = results_markdown(res, info, "cmd")
    assert "| car following |" in md and "## Targets" in md and "joint_minFDE_6 at least 40%" in md
    from agents.world_model.evaluate import compare_speed

    sp = compare_speed(cks, load_dataset(data_dir / "cf"), batch=8, repeats=3)
    assert set(sp) == {"s0", "s1"} and all(v["median_thread_ms"] > 0 and v["batch"] == 8 for v in sp.values())


def _written_out(m: JTPWM, b: dict, use_plan: torch.Tensor):
    """The model's function step by step as its docstring states it (no folded weights, no fused ops)."""
    F = torch.nn.functional
    hist, valid = b["hist"], b["valid"]
    B, N = valid.shape
    d, H, M = m.config.d_model, m.config.heads, m.config.modes

    def att(q, k, v, pad):
        dh = d // H
        q, k, v = (x.reshape(B, x.shape[1], H, dh).transpose(1, 2) for x in (q, k, v))
        a = ((q @ k.transpose(-1, -2)) / dh ** 0.5).masked_fill(pad[:, None, None, :], float("-inf")).softmax(-1)
        return (a @ v).transpose(1, 2).reshape(B, -1, d)

    x = hist.clone()
    x[..., [0, 1, 4, 5]] /= 10.0
    role = torch.ones(B, N, dtype=torch.long)
    role[:, 0] = 0
    q = m.track(torch.cat([x.reshape(B, N, -1), b["size"] / 5.0], -1)) + m.kind(b["kind"]) + m.role(role)
    pts = b["map_pts"] / 10.0
    seg = torch.cat([pts[:, :, 1:] - pts[:, :, :-1], pts[:, :, -1:] - pts[:, :, -2:-1]], 2)
    tok = m.point(torch.cat([pts, 5.0 * seg], -1).reshape(B, pts.shape[1], -1)) + m.token_type(b["map_type"]) \
        + m.signal(b["map_signal"])
    mk, mv = m.map_kv(torch.relu(tok)).chunk(2, -1)
    map_pad = ~b["map_mask"]
    map_pad[:, 0] = False
    plan = m.plan((b["plan"] / 10.0).reshape(B, -1))[:, None]
    last = hist[:, :, -1]
    rel = b["plan"][:, None, [4, 9, 14, 19, 24, 29]] - last[:, :, None, 0:2]
    c, s = last[:, :, None, 2], last[:, :, None, 3]
    rel = torch.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], -1)
    q = q + m.plan_rel(rel.reshape(B, N, -1) / 10.0) * use_plan[:, None, None].to(q.dtype)
    ctx_pad = torch.cat([~valid, ~use_plan[:, None]], 1)
    ctx_pad[:, 0] = False
    for blk in m.blocks:
        q = q + blk.cross_o(att(blk.cross_q(blk.n1(q)), mk, mv, map_pad))
        h = blk.n2(q)
        k, v = blk.self_attn.kv(torch.cat([h, plan], 1)).chunk(2, -1)
        q = q + blk.self_attn.o(att(blk.self_attn.q(h), k, v, ctx_pad))
        q = q + blk.ff(blk.n3(q))
    h = torch.relu(m.hidden(q[:, None] + m.mode.weight[None, :, None]))  # (B,M,N,d)
    loc = cv_rollout(hist)[:, None] + torch.cumsum(m.loc_head(h).reshape(B, M, N, HORIZON, 2), 3)
    scale = F.softplus(m.scale_head(h).reshape(B, M, N, HORIZON, 2) + 1.0) \
        * (1 + torch.arange(HORIZON, dtype=h.dtype) * 0.1)[:, None] + 0.02
    w = valid.to(h.dtype)[:, None, :, None]
    logits = m.score((h * w).sum(2) / w.sum(2).clamp(min=1.0)).squeeze(-1) / m.temperature
    return loc, scale, logits


def test_forward_equals_the_written_out_model(data_dir):
    """The folded, fused forward pass computes the same function (float64, so that a slip stands far above
    the float32 rounding of the fixed factors the model keeps as buffers)."""
    from agents.data.store import load_dataset

    ds = load_dataset(data_dir / "cf")
    b = gather_windows(ds.transitions, ds.map, window_starts(ds.transitions)[:6], WindowConfig(agents=4, map_tokens=8))
    b = {k: v.double() if v.is_floating_point() else v for k, v in b.items()}
    b["valid"][1, 1] = False  # a gap between present agents (packing must not assume present slots come first)
    b["valid"][2, 2:] = False
    v = b["valid"]
    assert (~v).any() and v.any()
    with torch.random.fork_rng():
        torch.manual_seed(1)
        m = JTPWM(ModelConfig(d_model=16, layers=2, heads=4, modes=3)).double()
        for p in m.loc_head.parameters():
            torch.nn.init.normal_(p, std=0.1)
    m.temperature.fill_(1.7)
    for use_plan in (torch.zeros(6, dtype=torch.bool), torch.ones(6, dtype=torch.bool),
                     torch.tensor([True, False, True, False, False, True])):
        with torch.no_grad():
            (loc, scale, logits), (w_loc, w_scale, w_logits) = m(b, use_plan), _written_out(m, b, use_plan)
            for got, want in ((loc, w_loc), (scale, w_scale)):  # present agents: the written-out function
                torch.testing.assert_close(got.transpose(1, 2)[v], want.transpose(1, 2)[v], rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(logits, w_logits, rtol=1e-5, atol=1e-5)
            # absent agents are not predicted: their constant-velocity extrapolation, scale 1
            cv = cv_rollout(b["hist"])[:, None].expand_as(loc)
            torch.testing.assert_close(loc.transpose(1, 2)[~v], cv.transpose(1, 2)[~v], rtol=1e-5, atol=1e-5)
            assert (scale.transpose(1, 2)[~v] == 1).all()
            p_loc, probs = m.predict(b, use_plan)
            assert torch.equal(p_loc, loc)
            dense = dict(b, valid=torch.ones_like(v))  # every slot present: the packing's copy-free path
            for got, want in zip(m(dense, use_plan), _written_out(m, dense, use_plan)):
                torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(probs, torch.softmax(_written_out(m, b, use_plan)[2], -1), rtol=1e-5, atol=1e-5)


def test_scenes_grouped_into_one_attention_problem_stay_apart(data_dir):
    """Several scenes share one block-diagonal self-attention problem (``scene_groups``): each scene's
    prediction is what it gets alone in its batch, and a changed parameter or dtype refreshes the folded
    weights inference caches."""
    from agents.data.store import load_dataset
    from agents.world_model.model import scene_groups

    assert scene_groups(64, 6) == 4 and scene_groups(64, 9) == 2 and scene_groups(6, 5) == 2
    assert scene_groups(7, 3) == 1 and scene_groups(8, 3) == 8
    ds = load_dataset(data_dir / "cf")
    b = gather_windows(ds.transitions, ds.map, window_starts(ds.transitions)[:8], WindowConfig(agents=4, map_tokens=8))
    b = {k: v.double() if v.is_floating_point() else v for k, v in b.items()}
    b["valid"][1:, 1] = False
    b["valid"][3, 2:] = False
    b["valid"][5, :] = torch.tensor([True, True, True, True])
    with torch.random.fork_rng():
        torch.manual_seed(2)
        m = JTPWM(ModelConfig(d_model=16, layers=2, heads=4, modes=3)).double()
        for p in m.loc_head.parameters():
            torch.nn.init.normal_(p, std=0.1)
    plan = torch.tensor([True, False] * 4)
    with torch.no_grad():
        loc, probs = m.predict(b, plan)  # 8 scenes of up to 5 keys: 4 scenes a problem
        for i in range(8):
            one = {k: v[i: i + 1] for k, v in b.items()}
            l1, p1 = m.predict(one, plan[i: i + 1])
            torch.testing.assert_close(loc[i: i + 1], l1, rtol=1e-9, atol=1e-9)
            torch.testing.assert_close(probs[i: i + 1], p1, rtol=1e-9, atol=1e-9)
        m.mode.weight.add_(0.5)  # a folded weight changed in place: the cache must see it
        loc, probs = m.predict(b, plan)
        torch.testing.assert_close(probs, _written_out(m, b, plan)[2].softmax(-1))
        m.float()  # a dtype change swaps every parameter's data
        b32 = {k: v.float() if v.is_floating_point() else v for k, v in b.items()}
        torch.testing.assert_close(m.predict(b32, plan)[0], loc.float(), rtol=1e-4, atol=1e-4)


def test_temperature_is_fitted_and_applied(data_dir, tmp_path):
    from agents.world_model.calibrate import calibrate_checkpoints, cross_entropy, fit_temperature

    g = torch.Generator().manual_seed(0)
    logits = 2.0 * torch.randn(20000, 6, generator=g, dtype=torch.float64)
    best = torch.multinomial(torch.softmax(logits / 2.5, -1), 1, generator=g)[:, 0]  # the truth: T = 2.5
    t = fit_temperature(logits, best)
    assert abs(t - 2.5) < 0.2 and cross_entropy(logits, best, t) < cross_entropy(logits, best, 1.0)
    ck = tmp_path / "c.pt"
    train([data_dir / "cf"], ck, TINY, TrainConfig(steps=2, batch_size=4, eval_interval=1, val_windows=8,
                                                   windows=WindowConfig(agents=4, map_tokens=8)), progress=False)
    model, meta = load_checkpoint(ck)
    assert meta["calibration"]["val_windows"] > 0 and meta["temperature"] > 0
    assert math.isclose(float(model.temperature), meta["temperature"], rel_tol=1e-6)  # a float32 buffer
    from agents.data.store import load_dataset

    ds = load_dataset(data_dir / "cf")
    b = gather_windows(ds.transitions, ds.map, window_starts(ds.transitions)[:4], WindowConfig(agents=4, map_tokens=8))
    (fit,) = calibrate_checkpoints([ck], ds)  # refitting gives the same T
    assert math.isclose(fit["temperature"], meta["temperature"], rel_tol=1e-6)
    meta["temperature"] = 0.0
    torch.save(meta, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="temperature"):
        load_checkpoint(tmp_path / "bad.pt")
    model.temperature.fill_(1.0)
    _, p1 = model.predict(b)
    model.temperature.fill_(4.0)
    _, p4 = model.predict(b)
    assert torch.equal(p1.argsort(-1), p4.argsort(-1)) and (p4.amax(-1) <= p1.amax(-1) + 1e-7).all()


def test_experiments_collect_what_the_data_root_lacks(tmp_path, monkeypatch):
    """One command from an empty data root: the suite is recorded (then skipped), trained, calibrated and
    evaluated into results.md (a tiny suite and model; the full run is the same path)."""
    import agents.data.collect as collect_mod
    from agents.world_model.experiments import SuiteConfig, ensure_data, run_experiments, suite_plan

    suite = SuiteConfig(tasks=("car_following",), parts=(3, 4), episodes=1, test_episodes=1, held_tasks=(),
                        bus_route=False, max_steps=45)
    assert [d for d, _ in suite_plan(suite)] == ["train/car_following-clean-p3", "train/car_following-noisy-p3",
                                                 "train/car_following-clean-p4", "train/car_following-noisy-p4",
                                                 "test/car_following"]
    root, docs = tmp_path / "data", tmp_path / "docs"
    run_experiments(root, tmp_path / "exp", docs, seeds=(0,), steps=2, progress=False, model_config=TINY, suite=suite,
                    train_config=TrainConfig(batch_size=4, eval_interval=1, val_windows=8,
                                             windows=WindowConfig(agents=4, map_tokens=8)), stride=4)
    assert all((root / d / "manifest.json").is_file() for d, _ in suite_plan(suite))
    md = (docs / "results.md").read_text()
    assert "after temperature scaling" in md and "before (T = 1)" in md and "| car following |" in md
    res = json.loads((docs / "results.json").read_text())
    assert res["temperature"]["jtpwm_seed0"] > 0 and res["data"][0]["episode_seeds"] == [10000]
    monkeypatch.setattr(collect_mod, "collect", lambda *a, **k: pytest.fail("finished datasets are recorded again"))
    assert ensure_data(root, suite, progress=False) == []
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        SuiteConfig(tasks=("nope",))
