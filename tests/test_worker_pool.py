"""Experiment scripts' process pools: ``kill PID`` of the script ends its workers too (an orphaned
worker went on writing results into a run directory deleted and recreated under it)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.worker_pool import worker_pool

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import os, sys, time
from pathlib import Path
from agents.worker_pool import worker_pool

def work(path):
    Path(path).write_text(str(os.getpid()))
    time.sleep(120)

if __name__ == "__main__":
    with worker_pool(1) as pool:
        pool.submit(work, sys.argv[1]).result()
"""


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.split(")")[-1].split()[0] != "Z"  # a zombie has ended


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_to_the_script_ends_its_workers(tmp_path):
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    pid_file = tmp_path / "worker.pid"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, str(script), str(pid_file)], env=env)
    try:
        deadline = time.monotonic() + 60
        while not (pid_file.exists() and pid_file.read_text()):
            assert proc.poll() is None, "the script ended before its worker started"
            assert time.monotonic() < deadline, "the worker never started"
            time.sleep(0.05)
        worker = int(pid_file.read_text())
        assert _alive(worker)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 128 + signal.SIGTERM
        deadline = time.monotonic() + 10
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(worker), f"worker {worker} outlived the script"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_workers_must_be_a_positive_int():
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="workers"):
            with worker_pool(bad):
                pass


def test_results_come_back_and_the_pool_closes():
    with worker_pool(1) as pool:
        assert pool.submit(pow, 2, 10).result() == 1024
