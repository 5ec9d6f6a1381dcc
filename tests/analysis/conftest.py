"""Fixtures: synthetic session archives with known answers (built in `synthetic_sessions`)."""
from __future__ import annotations

from pathlib import Path

import pytest
from synthetic_sessions import SyntheticSession, step_trial, suit_session, write_session


@pytest.fixture(scope="session")
def bench_step_archive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp_path = tmp_path_factory.mktemp("bench")
    trials = [step_trial(c, a, tau) for c, tau in (("DF", 0.08), ("IF", 0.2)) for a in (30.0, 90.0, 150.0)]
    trials.append(step_trial("DF", 150.0, 0.08, reach=0.8))
    return write_session(tmp_path / "B01_bench-step.mcap", SyntheticSession("bench-step", "bench", "B01", trials))


@pytest.fixture(scope="session")
def suit_archive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Read-only: tests that change it copy it first."""
    tmp_path = tmp_path_factory.mktemp("suit")
    return write_session(tmp_path / "P01_suit-study.mcap", suit_session("P01"))
