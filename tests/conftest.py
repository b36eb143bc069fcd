"""Shared fixtures. Others may append fixtures below; keep each one documented."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

DATA = Path(__file__).parent / "data"

# session fixtures that build the project's FMUs once (tests/fmu_fixtures.py)
pytest_plugins = ["fmu_fixtures"]


@pytest.fixture(scope="session")
def cases() -> dict[str, Any]:
    """The published reference cases (tests/data/cases.json), read once per session."""
    with (DATA / "cases.json").open(encoding="utf-8") as fh:
        return json.load(fh)
