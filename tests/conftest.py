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


@pytest.fixture(scope="session")
def paper_trial0():
    """(scenario, record) of the paper experiment's trial 0 through the byte path, seed 1:
    recorded once for the session, read (never changed) by several files' tests."""
    from dcl_hil.experiment.trial import record_trial
    from dcl_hil.scenario import load_scenario

    scenario = load_scenario("paper-experiment")
    return scenario, record_trial(scenario, 0, seed=1)
