"""Summaries of ``unicve-sim run ... --json`` files as the README's driving tables.

``python -m bench.driving_tables OUT_DIR --json docs/results/driving.json --md docs/results/driving.md``
reads every ``<task>_<driver>.json`` in ``OUT_DIR`` (the per-episode files are large: profiles) and
writes the mean RC / DS / extended DS, infraction counts, statuses and per-scenario scores per task and
driver, with the command that made each file and the seed of each of its episodes: ``run --seed S
--episodes N`` seeds episode k with S + k, so ``run TASK --seed S+k --episodes 1`` replays any one alone.
Files made before per-episode seeds (one environment seeded S, reset N times) are recognised by all
their episodes carrying the same seed, and said so in ``seeding``.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path
from typing import Any

DRIVERS = ("expert", "no_interaction")
LEGEND = ("Scored by CARLA leaderboard 1.0's rules (`unicve_sim.metrics`, checked rule by rule in "
          "`tests/test_carla_rules.py`): RC, penalty (with the outside-route-lanes factor) and DS are means over "
          "the episodes, DS sd their sample standard deviation, inf/km the leaderboard's sum over episodes of "
          "each episode's penalised infractions (LB1.0 and extension types, events excluded) per km driven "
          "(episodes at RC 0 left out), outside lanes % the mean share of the route "
          "advanced outside the route lanes (an opposite lane, or off every lane). ext DS also charges the "
          "extension infractions (yield failure, missed pickup, unneeded stop, hard braking imposed).")
#: the paper's order of the route's scenarios
SCENARIOS = ("left_turn", "bus_stop", "narrow_road", "crosswalk", "overtake")


def seeding(seed: int, episode_seeds: list) -> str:
    """How the episodes of a run file were seeded, in words."""
    n = len(episode_seeds)
    if episode_seeds == [seed + k for k in range(n)]:
        return f"episode k seeded {seed} + k" if n > 1 else f"seeded {seed}"
    if n > 1 and all(s == seed for s in episode_seeds):
        return f"one environment seeded {seed}, reset {n} times (before per-episode seeds)"
    return "episode seeds " + ", ".join(str(s) for s in episode_seeds)


def summarise(path: Path) -> dict[str, Any]:
    r = json.loads(path.read_text())
    eps = r["episodes"]
    seeds = [e.get("meta", {}).get("seed", r["seed"]) for e in eps]
    counts: collections.Counter = collections.Counter()
    statuses: collections.Counter = collections.Counter()
    for e in eps:
        statuses[e["result"]["status"]] += 1
        for inf in e["infractions"]:
            counts[inf["type"]] += 1
    s = r["summary"]
    off = [e["result"].get("off_route_fraction") for e in eps]
    out = {"task": r["task"], "driver": r["driver"], "seed": r["seed"], "episodes": len(eps), "route_completion": s["route_completion"], "driving_score": s["driving_score"],
           "extended_driving_score": s["extended_driving_score"],
           # LB1.0's spread (sample std), its infractions per km (per route, summed) and the outside-lanes share
           "infraction_penalty": s.get("infraction_penalty"), "driving_score_std": s.get("driving_score_std"),
           "infractions_per_km": s.get("infractions_per_km"),
           "off_route_percent": 100.0 * sum(off) / len(off) if off and None not in off else None,
           "infractions": dict(sorted(counts.items())),
           "statuses": dict(statuses), "mean_sim_s": sum(e["result"]["duration_s"] for e in eps) / len(eps),
           "seeds": seeds, "seeding": seeding(r["seed"], seeds),
           "command": f"unicve-sim run {r['task']} --driver {r['driver']} --seed {r['seed']} --episodes {len(eps)}"}
    if "scenarios" in s and len(s["scenarios"]) > 1:
        keys = sorted(s["scenarios"], key=lambda k: SCENARIOS.index(k) if k in SCENARIOS else len(SCENARIOS))
        out["scenarios"] = {k: {m: s["scenarios"][k][m] for m in ("route_completion", "driving_score",
                                                                     "extended_driving_score")} for k in keys}
    return out


def _fmt_inf(d: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in d.items()) or "-"


def _num(v: Any, digits: int) -> str:
    return "-" if v is None or v != v else f"{v:.{digits}f}"  # None: an older file; v != v: NaN (one episode)


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["| task | driver | episodes | RC | DS | ext DS | penalty | DS sd | inf/km | outside lanes % | statuses "
             "| infractions |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        st = ", ".join(f"{k} {v}" for k, v in r["statuses"].items())
        lines.append(f"| {r['task']} | {r['driver']} | {r['episodes']} | {r['route_completion']:.1f} | "
                     f"{r['driving_score']:.1f} | {r['extended_driving_score']:.1f} | "
                     f"{_num(r.get('infraction_penalty'), 3)} | {_num(r.get('driving_score_std'), 1)} | "
                     f"{_num(r.get('infractions_per_km'), 2)} | {_num(r.get('off_route_percent'), 1)} | {st} | "
                     f"{_fmt_inf(r['infractions'])} |")
    for r in rows:
        if "scenarios" in r:
            lines += ["", f"{r['task']}, {r['driver']}, per scenario (mean over {r['episodes']} episodes):", "",
                      "| scenario | RC | DS | ext DS |", "|---|---|---|---|"]
            for k, v in r["scenarios"].items():
                lines.append(f"| {k} | {v['route_completion']:.1f} | {v['driving_score']:.1f} | "
                             f"{v['extended_driving_score']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json, atomic_write_text

    p = argparse.ArgumentParser(prog="driving_tables", description=__doc__)
    p.add_argument("out_dir")
    p.add_argument("--json")
    p.add_argument("--md")
    a = p.parse_args(argv)
    files = sorted(Path(a.out_dir).glob("*.json"))
    rows = [summarise(f) for f in files]
    order = {d: i for i, d in enumerate(DRIVERS)}
    rows.sort(key=lambda r: (r["task"] != "bus_route", r["task"], order.get(r["driver"], 9)))
    md = markdown(rows)
    print(md)
    if a.json:
        atomic_write_json(a.json, {"rows": rows})
    if a.md:
        schemes = sorted({r["seeding"] for r in rows})
        atomic_write_text(a.md, "# Driving results\n\nMade by `python -m bench.driving_tables` from the JSON of "
                                "the commands in each row's `command` (`docs/results/driving.json`); seeding: "
                                + "; ".join(schemes) + ".\n\n" + LEGEND + "\n\n" + md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
