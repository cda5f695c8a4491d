"""The one way the Python tests reach the shared fixtures
(``$MUSCLESPACE_SHARED/fixtures``, else ``<repo>/../shared/fixtures``).

A missing fixture skips the test with a message, except under ``CI=true``,
where it fails. The Rust tests do the same (tests/common/shared_fixtures.rs).
"""
from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ENV = "MUSCLESPACE_SHARED"


def under_ci() -> bool:
    return os.environ.get("CI", "").lower() == "true"


def shared_dir() -> Path:
    env = os.environ.get(ENV)
    return Path(env) if env else REPO.parent / "shared"


def fixture(rel: str | Path, skip) -> Path:
    """``<shared>/fixtures/<rel>`` if it exists; else ``skip(msg)`` (pytest.skip or
    a script's own), or an AssertionError under CI=true."""
    p = shared_dir() / "fixtures" / rel
    if p.exists():
        return p
    msg = f"fixture {p} not found (set MUSCLESPACE_SHARED to the shared/ folder)"
    if under_ci():
        raise AssertionError("CI=true: " + msg)
    skip(msg)
    raise AssertionError("skip() returned")  # pragma: no cover


def point_at_shared(text: str) -> str:
    """``text`` (a README example, a shipped config) with its ``../shared``
    paths pointed at the shared folder in use."""
    return text.replace("../shared", str(shared_dir()))


def set_shared_env(monkeypatch):
    """Points MUSCLESPACE_SHARED at the shared folder in use (for code under test)."""
    monkeypatch.setenv(ENV, str(shared_dir()))
