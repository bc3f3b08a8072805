"""Shared test fixtures. Area-specific fixtures live in tests/<area>/conftest.py."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _shared_root() -> Path:
    return Path(os.environ.get("V2IMAP_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` — the real public recordings; tests using it skip when absent."""
    path = _shared_root() / "data"
    if not path.is_dir():
        pytest.skip("../shared/data is absent")
    return path


@pytest.fixture(scope="session")
def shared_anchors() -> Path:
    path = _shared_root() / "anchors"
    if not path.is_dir():
        pytest.skip("../shared/anchors is absent")
    return path
