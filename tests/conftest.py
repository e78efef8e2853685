"""Shared pytest setup.

``--full`` runs the full-size version of each end-to-end check; the default size is the short one CI
runs. Nothing is skipped in CI (``CI=true``); elsewhere the browser check skips where Chromium is
missing (``tests/test_viewer.py``), and the Ray backend's checks where Ray (the ``distributed`` extra) is
not installed (``tests/test_distributed.py``).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest  # noqa: E402


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--full", action="store_true", default=False, help="full-size end-to-end checks")


@pytest.fixture(scope="session")
def full(request: pytest.FixtureRequest) -> bool:
    """True when the full-size (benchmark-sized) versions of end-to-end checks were asked for."""
    return bool(request.config.getoption("--full"))
