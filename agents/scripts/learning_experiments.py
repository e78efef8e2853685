"""The learning comparison from scratch: UniCVE vs SAC vs BC at equal environment frames, 3 seeds each.

One command records the expert data, trains every run, evaluates every policy on held-out test seeds and
writes the tables and learning curves::

    python -m agents.scripts.learning_experiments --task unprotected_left_turn --out out/learning \
        --docs docs/learning

Frames: every algorithm is charged ``expert_frames`` environment frames in all. BC clones the whole expert
set; SAC and UniCVE clone its first half (``--warm-fraction``) as a warm start, then collect the other
half themselves; with ``--demo-ratio X`` that share of every SAC and UniCVE update batch replays the
warm-start expert transitions (``TrainConfig.demo_ratio``). A clone keeps only the episodes the expert
completed (noise-injected episodes that ended blocked are mostly standing still); the frames of the
dropped episodes are still charged. Seeds: the expert data uses seeds from 2000, training environments
seed x 10000 on, validation (curves) VALIDATION_SEEDS, the final table TEST_SEED_BASE on: no evaluation
episode was trained on, and nothing was tuned on the test seeds. Runs that finished are kept (re-running
resumes); a finished run with other settings in the same ``--out`` is refused, not reported as this one.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.scripts.config import TEST_SEED_BASE, TrainConfig
from agents.worker_pool import worker_pool

ALGOS = ("unicve", "sac", "bc")
EXPERT_SEED = 2000


def collect_expert(task: str, out: Path, episodes: int, noisy_fraction: float = 0.75,
                   intention: str | None = None) -> list[str]:
    """Clean and noise-injected expert episodes (the noise covers recoveries); returns the dataset dirs.
    ``intention``: also record the pedestrian_intent observation from that source."""
    from agents.data.collect import CollectConfig, collect

    n_noisy = int(round(episodes * noisy_fraction))
    sets = [("clean", episodes - n_noisy, 0.0, EXPERT_SEED), ("noisy", n_noisy, 0.1, EXPERT_SEED + 500)]
    dirs = []
    for name, n, sigma, seed in sets:
        d = out / "data" / f"{task}-{name}"
        if not (d / "manifest.json").exists() and n > 0:
            collect(CollectConfig(task=task, driver="expert", episodes=n, seed=seed, action_noise=sigma,
                                  noise_hold=5 if sigma else 1, intention=intention), d, progress=False)
        if n > 0:
            dirs.append(str(d))
    return dirs


def expert_subset(task: str, out: Path, source: list[str], fraction: float) -> tuple[str, int, int]:
    """The first ``fraction`` of the recorded expert transitions (cut on an episode boundary, in recording
    order), keeping only the episodes the expert completed: a noise-injected episode that ended blocked or
    timed out is mostly the bus standing still, which a clone would learn as the answer. Returns the
    dataset dir, the recorded frames the cut spans (what the environment was stepped for: every
    algorithm is charged those) and the frames kept."""
    from agents.data.store import load_dataset, write_dataset

    d = out / "data" / f"{task}-completed{int(round(fraction * 100))}"
    if not (d / "manifest.json").exists():
        ds = load_dataset(source)
        tr = ds.transitions
        key = tr["dataset"] * 100_000 + tr["episode"]
        cut = int(len(tr) * fraction)
        while 0 < cut < len(tr) and key[cut] == key[cut - 1]:
            cut += 1  # end on an episode boundary
        status = {i * 100_000 + e["episode"]: e["status"] for i, m in enumerate(ds.manifests)
                  for e in m["per_episode"]}
        keep_keys = [k for k in key[:cut].unique().tolist() if status[k] == "completed"]
        dropped = sorted({k for k in key[:cut].unique().tolist()} - set(keep_keys))
        mask = torch.isin(key[:cut], torch.tensor(keep_keys, dtype=key.dtype))
        manifest = {**ds.manifests[0], "transitions": int(mask.sum()), "recorded_transitions": cut,
                    "subset_of": source, "fraction": fraction, "kept": "episodes the expert completed",
                    "dropped_episodes": [{"dataset": source[k // 100_000], "episode": k % 100_000,
                                          "status": status[k]} for k in dropped]}
        write_dataset(d, tr[:cut][mask].clone(), ds.map, manifest)
    m = json.loads((d / "manifest.json").read_text())
    return str(d), int(m["recorded_transitions"]), int(m["transitions"])


def run_one(cfg: TrainConfig, out: Path) -> dict[str, Any]:
    """The run's result: read back when ``out`` holds a finished run of this configuration, refused when it
    holds another (a table would name settings that did not make it), else trained or resumed."""
    from agents.scripts.train import same_run, train

    if (out / "result.json").exists():
        saved = TrainConfig.load(out / "config.json")
        if not same_run(saved, cfg):
            changed = sorted(k for k, v in cfg.to_dict().items() if saved.to_dict().get(k) != v)
            raise ValueError(f"{out} holds a finished run with other settings ({', '.join(changed)}): "
                             f"choose another --out")
        return json.loads((out / "result.json").read_text())
    return train(cfg, out, resume=(out / "checkpoint.pt").exists(), progress=False)


def evaluate_policy(driver: str, task: str, seeds: list[int], cache: Path | None = None) -> list[dict[str, Any]]:
    """Episodes under the leaderboard's rules (collisions do not end a route), except that a bus standing
    60 s with no red light ahead is ended as blocked (LB1.0 waits 180 s; RC is the same). With ``cache``,
    rows of the same driver file, task and seeds are read back instead of driven again."""
    from agents.drivers.base import parse_policy_spec
    from unicve_sim.io import atomic_write_json

    key = {"driver": driver, "task": task, "seeds": seeds}
    if cache is not None and cache.exists():
        saved = json.loads(cache.read_text())
        policy = parse_policy_spec(driver)
        policy_file = policy[0] if policy is not None else None
        fresh = policy_file is None or policy_file.stat().st_mtime <= saved.get("time", 0)
        if saved.get("key") == key and fresh:
            return saved["rows"]
    rows = _drive(driver, task, seeds)
    if cache is not None:
        atomic_write_json(cache, {"key": key, "rows": rows, "time": time.time()})
    return rows


def _drive(driver: str, task: str, seeds: list[int]) -> list[dict[str, Any]]:
    from agents.drivers import make_driver
    from agents.rl.envs import DriverPolicy, make_env
    from agents.rl.episode import EpisodeConfig

    env = make_env(task, seed=seeds[0], episode=EpisodeConfig(end_on_collision=False, stall_s=60.0))
    policy = DriverPolicy(make_driver(driver), env)
    rows = []
    for s in seeds:
        env.set_seed(s)
        td = env.rollout(50_000, policy=policy, break_when_any_done=True)
        res = env.last_record.result
        inf = {t.value: n for t, n in res.infractions.items() if n}
        rows.append({"seed": s, "route_completion": res.route_completion, "driving_score": res.driving_score,
                     "extended_driving_score": res.extended_driving_score, "return": float(td["next", "reward"].sum()),
                     "collisions": sum(n for k, n in inf.items() if k.startswith("collision")),
                     "completed": res.status.value == "completed", "status": res.status.value, "infractions": inf,
                     "scenarios": scenario_events(env.last_record.meta),
                     # where the penalised infractions happened (the leaderboard's types and the extensions)
                     "where": [{"type": i.type.value, "time_s": round(i.time_s, 2), "x": round(i.position[0], 1),
                                "y": round(i.position[1], 1), "actor": i.actor_name}
                               for i in env.last_record.infractions if not i.type.is_event]})
    env.close()
    return rows


#: what each pedestrian scenario's monitor reports that the tables count (``meta["scenarios"][name]``)
SCENARIO_EVENTS = {"bus_stop": ("requests", "pickups", "missed_pickups"),
                   "crosswalk": ("yield_required", "yield_failures")}


def scenario_events(meta: dict) -> dict[str, dict[str, Any]]:
    """The pickups and yields of one episode record, per scenario the route held."""
    return {name: {k: sc.get(f"event_{k}") for k in SCENARIO_EVENTS[name]}
            for name, sc in (meta.get("scenarios") or {}).items() if name in SCENARIO_EVENTS}


def _mean_std(rows: list[dict], key: str) -> tuple[float, float]:
    v = np.array([r[key] for r in rows], float)
    return float(v.mean()), float(v.std())


def main(argv=None) -> int:
    from unicve_sim.io import atomic_write_json, atomic_write_text

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--task", default="unprotected_left_turn", help="task of the comparison")
    p.add_argument("--out", type=Path, required=True, help="data and runs")
    p.add_argument("--docs", type=Path, default=None, help="write results.md, results.json and the curves here")
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    p.add_argument("--seeds", type=int, default=3, help="training seeds per algorithm")
    p.add_argument("--rl-seeds", type=int, default=None,
                   help="training seeds of SAC and UniCVE when fewer than --seeds (default: --seeds)")
    p.add_argument("--expert-episodes", type=int, default=40, help="expert episodes recorded")
    p.add_argument("--warm-fraction", type=float, default=0.5, help="share of the expert frames RL clones first")
    p.add_argument("--bc-steps", type=int, default=3000, help="gradient steps of BC (and of the warm start: half)")
    p.add_argument("--test-episodes", type=int, default=20, help="held-out test episodes per policy")
    p.add_argument("--eval-every", type=int, default=2000, help="frames between validation points")
    p.add_argument("--workers", type=int, default=2, help="runs trained at once")
    p.add_argument("--world-model", default=None, help="JTPWM checkpoint for UniCVE (default: the shipped one)")
    p.add_argument("--blend", type=float, default=TrainConfig().blend, help="UniCVE's weight of Q_w")
    p.add_argument("--bc-lambda", type=float, default=TrainConfig().bc_lambda,
                   help="TD3+BC weight of the SAC actor loss after the warm start (SAC and UniCVE alike)")
    p.add_argument("--demo-ratio", type=float, default=TrainConfig().demo_ratio,
                   help="share of every SAC and UniCVE update batch replayed from the warm-start expert transitions")
    p.add_argument("--target-entropy", type=float, default=TrainConfig().target_entropy,
                   help="SAC's entropy target for SAC and UniCVE (default: -dim(A))")
    p.add_argument("--critic-warmup", type=int, default=TrainConfig().critic_warmup_updates,
                   help="updates of the critics alone after the warm start")
    p.add_argument("--max-episode-steps", type=int, default=TrainConfig().max_episode_steps,
                   help="truncate training and validation episodes (bus_route needs ~2,600 steps of 0.1 s)")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    a.out.mkdir(parents=True, exist_ok=True)
    data = collect_expert(a.task, a.out, a.expert_episodes)
    total = sum(json.loads((Path(d) / "manifest.json").read_text())["transitions"] for d in data)
    clone, _, clone_kept = expert_subset(a.task, a.out, data, 1.0)
    warm, warm_frames, warm_kept = expert_subset(a.task, a.out, data, a.warm_fraction)
    own = total - warm_frames
    print(f"expert frames {total} ({clone_kept} in completed episodes, what BC clones): RL warm start "
          f"{warm_frames} ({warm_kept} cloned), own interaction {own}", flush=True)
    base = TrainConfig(task=a.task, eval_every=a.eval_every, checkpoint_every=a.eval_every,
                       eval_seeds=(900_000, 900_001, 900_002), max_episode_steps=a.max_episode_steps)
    jobs = {}
    for algo in a.algos:
        n_seeds = a.seeds if algo == "bc" or a.rl_seeds is None else a.rl_seeds
        for seed in range(n_seeds):
            if algo == "bc":
                cfg = replace(base, algo="bc", frames=a.bc_steps, bc_data=(clone,), seed=seed,
                              checkpoint_every=a.bc_steps)
            else:
                cfg = replace(base, algo=algo, frames=own, bc_data=(warm,), bc_steps=a.bc_steps // 2, seed=seed,
                              init_random_frames=0, world_model=a.world_model if algo == "unicve" else None,
                              blend=a.blend, bc_lambda=a.bc_lambda, critic_warmup_updates=a.critic_warmup,
                              demo_ratio=a.demo_ratio, target_entropy=a.target_entropy)
            jobs[(algo, seed)] = (cfg, a.out / "runs" / f"{algo}_seed{seed}")
    with worker_pool(a.workers) as pool:
        futures = {k: pool.submit(run_one, cfg, path) for k, (cfg, path) in jobs.items()}
        results = {k: f.result() for k, f in futures.items()}
    print(f"training done ({time.perf_counter() - t0:.0f} s)", flush=True)
    test_seeds = [TEST_SEED_BASE + i for i in range(a.test_episodes)]
    drivers = {f"{algo}_seed{seed}": (f"policy:{path / 'policy.pt'}", path / "test_eval.json")
               for (algo, seed), (_, path) in jobs.items()}
    drivers.update({d: (d, a.out / f"{d}_test_eval.json") for d in ("expert", "no_interaction")})
    with worker_pool(a.workers) as pool:
        futures = {name: pool.submit(evaluate_policy, drv, a.task, test_seeds, cache)
                   for name, (drv, cache) in drivers.items()}
        evals = {name: f.result() for name, f in futures.items()}
    summary = []
    for algo in [*a.algos, "expert", "no_interaction"]:
        names = [n for n in evals if n == algo or n.startswith(f"{algo}_seed")]
        per_seed = [{k: _mean_std(evals[n], k)[0] for k in ("route_completion", "driving_score",
                                                          "extended_driving_score", "collisions", "completed")}
                    for n in names]
        row = {"algo": algo, "seeds": len(names)}
        for k in ("route_completion", "driving_score", "extended_driving_score", "collisions", "completed"):
            v = np.array([ps[k] for ps in per_seed])
            row[k] = float(v.mean())
            row[f"{k}_std_over_seeds"] = float(v.std())
        if algo in a.algos:
            res = [r for (al, _), r in results.items() if al == algo]
            row["env_frames"] = total
            row["wall_s_mean"] = float(np.mean([r["wall_s"] for r in res]))
            row["updates_mean"] = float(np.mean([r["updates"] for r in res]))
        summary.append(row)
    out = {"task": a.task, "expert_frames": total, "expert_frames_cloned": clone_kept,
           "warm_start_frames": warm_frames, "warm_start_frames_cloned": warm_kept, "own_frames": own,
           "demo_ratio": a.demo_ratio, "target_entropy": a.target_entropy, "bc_lambda": a.bc_lambda,
           "critic_warmup": a.critic_warmup,
           "test_seeds": test_seeds, "summary": summary, "evaluations": evals,
           "curves": {f"{k[0]}_seed{k[1]}": r["history"] for k, r in results.items()},
           "wall_s": time.perf_counter() - t0}
    atomic_write_json(a.out / "results.json", out)
    if a.docs is not None:
        a.docs.mkdir(parents=True, exist_ok=True)
        atomic_write_json(a.docs / "results.json", out)
        atomic_write_text(a.docs / "results.md", markdown(out))
        plot_curves(out, a.docs / "learning_curves.png")
    print(markdown(out))
    return 0


def markdown(out: dict[str, Any]) -> str:
    kept = ""
    if "expert_frames_cloned" in out:
        kept = (f" Clones keep the episodes the expert completed: BC {out['expert_frames_cloned']} frames, the "
                f"warm start {out['warm_start_frames_cloned']}; the dropped episodes' frames are charged all the same.")
    replay = ""
    if out.get("demo_ratio"):
        replay = (f" Expert replay: {out['demo_ratio']:g} of every SAC and UniCVE update batch is warm-start expert "
                  f"transitions (demo_ratio).")
    elif "demo_ratio" in out:
        replay = " Expert replay: none (demo_ratio 0)."
    if out.get("target_entropy") is not None:
        replay += f" SAC entropy target {out['target_entropy']:g} (default -3)."
    if "bc_lambda" in out:
        replay += (f" TD3+BC weight of the SAC actor loss bc_lambda {out['bc_lambda']:g}, "
                   f"{out['critic_warmup']} critic-only updates after the warm start.")
    lines = [f"Task `{out['task']}`; every algorithm {out['expert_frames']} environment frames (SAC and UniCVE: "
             f"{out['warm_start_frames']} expert frames recorded for the warm start + {out['own_frames']} of their "
             f"own; BC: all {out['expert_frames']} expert frames).{kept} Test: {len(out['test_seeds'])} held-out seeds "
             f"({out['test_seeds'][0]}..{out['test_seeds'][-1]}), mean over training seeds (std over seeds)."
             f"{replay}", "",
             *TEST_TABLE_HEADER]
    lines += [test_table_row(r["algo"], r) for r in out["summary"]]
    return "\n".join(lines) + "\n"


#: the test table's columns, shared by every learning script's report so their tables compare
TEST_TABLE_HEADER = ("| driver | seeds | RC | DS | extended DS | collisions / episode | completed | updates | wall s / run |",
                     "|---|---|---|---|---|---|---|---|---|")


def test_table_row(name: str, r: dict[str, Any]) -> str:
    """One driver's row of the test table: means, with the std over training seeds when there are several."""
    def f(k: str) -> str:
        return f"{r[k]:.1f} ({r[k + '_std_over_seeds']:.1f})" if r["seeds"] > 1 else f"{r[k]:.1f}"
    return (f"| {name} | {r['seeds']} | {f('route_completion')} | {f('driving_score')} | "
            f"{f('extended_driving_score')} | {r['collisions']:.2f} | {100 * r['completed']:.0f} % | "
            f"{r.get('updates_mean', 0):.0f} | {r.get('wall_s_mean', 0):.0f} |")


def plot_curves(out: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    colours = {"unicve": "tab:green", "sac": "tab:blue", "bc": "tab:orange"}
    for algo, c in colours.items():
        runs = [h for k, h in out["curves"].items() if k.startswith(f"{algo}_seed")]
        if not runs:
            continue
        if algo == "bc":  # charged every recorded expert frame, the dropped episodes' included
            runs = [[{**p, "frames": out["expert_frames"]} for p in h] for h in runs]
        else:  # RL: the expert frames recorded for its warm start, then its own
            runs = [[{**p, "frames": p["frames"] + out["warm_start_frames"]} for p in h] for h in runs]
        for h in runs:
            ax.plot([p["frames"] for p in h], [p["driving_score"] for p in h], color=c, alpha=0.35, lw=1)
        n = min(len(h) for h in runs)
        if n == 1:  # one point per run (BC: its final clone)
            fr = np.array([h[-1]["frames"] for h in runs])
            ds = np.array([h[-1]["driving_score"] for h in runs])
            ax.errorbar(fr.mean(), ds.mean(), yerr=ds.std(), fmt="o", color=c, capsize=4,
                        label=f"{algo} (mean of {len(runs)}, at its expert frames)")
        elif n:
            fr = np.array([p["frames"] for p in runs[0][:n]])
            ds = np.array([[p["driving_score"] for p in h[:n]] for h in runs])
            ax.plot(fr, ds.mean(0), color=c, lw=2.5, label=f"{algo} (mean of {len(runs)})")
            ax.fill_between(fr, ds.mean(0) - ds.std(0), ds.mean(0) + ds.std(0), color=c, alpha=0.12)
    ax.set_xlabel("environment frames (expert frames recorded + own frames)")
    ax.set_ylabel("validation DS")
    ax.set_title(f"{out['task']}: validation driving score during training")
    ax.set_ylim(0, 105)
    ax.legend()
    fig.tight_layout()
    from unicve_sim.io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
