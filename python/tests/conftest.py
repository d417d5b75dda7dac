"""Shared fixtures: the repository's files and the `sacmrl` binary the parity tests compare
with (SACMRL_BIN, else target/release/sacmrl, else target/debug/sacmrl)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def sacmrl_binary() -> Path | None:
    explicit = os.environ.get("SACMRL_BIN")
    if explicit:
        return Path(explicit)
    for profile in ("release", "debug"):
        candidate = REPO / "target" / profile / "sacmrl"
        if candidate.exists():
            return candidate
    found = shutil.which("sacmrl")
    return Path(found) if found else None


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def sacmrl_bin() -> Path:
    binary = sacmrl_binary()
    if binary is None:
        pytest.skip("no sacmrl binary (build it with cargo build -p sacmrl, or set SACMRL_BIN)")
    return binary
