"""A process pool whose workers end with the script that started them.

``kill PID`` sends SIGTERM to the script alone: a plain ``ProcessPoolExecutor``'s workers are orphaned
and go on training and writing ``result.json`` into run directories, perhaps ones deleted and recreated
since. Here SIGTERM, Ctrl-C and any error terminate the workers before the script exits.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import threading
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any


def _terminate_children() -> None:
    for p in multiprocessing.active_children():
        p.terminate()


@contextlib.contextmanager
def worker_pool(workers: int, **kwargs: Any) -> Iterator[ProcessPoolExecutor]:
    """``ProcessPoolExecutor(max_workers=workers, **kwargs)`` whose workers do not outlive this process."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    pool = ProcessPoolExecutor(max_workers=workers, **kwargs)
    main = threading.current_thread() is threading.main_thread()  # signal handlers live in the main thread

    def on_sigterm(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, on_sigterm) if main else None
    try:
        yield pool
    except BaseException:
        _terminate_children()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)


__all__ = ["worker_pool"]
