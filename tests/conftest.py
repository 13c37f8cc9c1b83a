"""Shared test fixtures: paths to ../shared beside the checkout."""

from __future__ import annotations

import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> pathlib.Path:
    if not SHARED.is_dir():
        pytest.fail(f"../shared is missing beside the checkout (looked at {SHARED})")
    return SHARED
