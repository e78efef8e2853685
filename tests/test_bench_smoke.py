"""The benchmark suite runs (a seconds-long smoke run); timings are never asserted in tests."""

from __future__ import annotations

import json

from bench import run_all


def test_bench_quick_run_writes_json_with_targets(tmp_path):
    path = tmp_path / "bench.json"
    assert run_all.main(["--quick", "--no-pin", "--only", "env", "lidar", "--json", str(path)]) == 0
    res = json.loads(path.read_text())
    env = res["sections"]["env"]
    assert env["status"] == "ok"
    assert {r["task"] for r in env["tasks"]} >= {"free_drive"}
    assert all(r["overhead_ratio"] > 0 for r in env["tasks"])
    assert res["machine"]["cores"] >= 1 and res["targets"]
    assert any("MetaDrive" in p["peer"] for p in env["peers"])
    assert res["sections"]["lidar"]["status"] == "ok"


def test_update_replaces_only_the_sections_run(tmp_path):
    path = tmp_path / "bench.json"
    assert run_all.main(["--quick", "--no-pin", "--only", "lidar", "--json", str(path)]) == 0
    first = json.loads(path.read_text())
    first["sections"]["kept"] = {"status": "ok", "targets": [{"target": "t", "measured": 1, "bar": "<= 2",
                                                               "met": True}]}
    path.write_text(json.dumps(first))
    assert run_all.main(["--quick", "--no-pin", "--only", "lidar", "--json", str(path), "--update",
                         "--markdown", str(tmp_path / "r.md")]) == 0
    res = json.loads(path.read_text())
    assert res["machine"] == first["machine"] and set(res["sections"]) == {"lidar", "kept"}
    assert [u["sections"] for u in res["updates"]] == [["lidar"]]
    assert {t["section"] for t in res["targets"]} >= {"kept"}
    assert "(`--update`), replacing section(s) lidar" in (tmp_path / "r.md").read_text()
