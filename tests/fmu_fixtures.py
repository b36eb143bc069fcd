"""Session fixtures that build the project's FMUs once per test session (loaded by conftest.py).

Every FMU is compiled from ``fmus/`` into a temporary cache folder of the session, so the tests
never depend on (or pollute) the user's cache. Use the factory :func:`build_project_fmu` for any
model/version, or the named fixtures (``pg_cstr_fmu2``, ``column_fmu3``, ...).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmu_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Cache folder of this session's FMU builds.

    Under pytest-xdist the workers of one session share the folder (builds are moved into place
    atomically, so a worker never sees a half-written FMU and each FMU is usually built once).
    """
    if os.environ.get("PYTEST_XDIST_WORKER"):
        shared = tmp_path_factory.getbasetemp().parent / "fmu-cache"
        shared.mkdir(exist_ok=True)
        return shared
    return tmp_path_factory.mktemp("fmu-cache")


@pytest.fixture(scope="session")
def build_project_fmu(fmu_cache: Path) -> Callable[[str, int], Path]:
    """Factory ``build(name, fmi_version) -> Path`` that builds each FMU at most once per session."""
    from crbridge_fmus.build import build_fmu

    built: dict[tuple[str, int], Path] = {}

    def build(name: str, fmi_version: int = 2) -> Path:
        key = (name, int(fmi_version))
        if key not in built:
            built[key] = build_fmu(name, fmi_version, cache_dir=fmu_cache)
        return built[key]

    return build


@pytest.fixture(scope="session")
def pg_cstr_fmu2(build_project_fmu: Callable[[str, int], Path]) -> Path:
    """The PG CSTR FMU, FMI 2.0 (ME + CS)."""
    return build_project_fmu("pg_cstr", 2)


@pytest.fixture(scope="session")
def pg_cstr_fmu3(build_project_fmu: Callable[[str, int], Path]) -> Path:
    """The PG CSTR FMU, FMI 3.0 (ME + CS)."""
    return build_project_fmu("pg_cstr", 3)


@pytest.fixture(scope="session")
def two_cstr_fmu2(build_project_fmu: Callable[[str, int], Path]) -> Path:
    """Two CSTRs in series, FMI 2.0."""
    return build_project_fmu("two_cstr", 2)


@pytest.fixture(scope="session")
def two_cstr_fmu3(build_project_fmu: Callable[[str, int], Path]) -> Path:
    """Two CSTRs in series, FMI 3.0."""
    return build_project_fmu("two_cstr", 3)


@pytest.fixture(scope="session")
def column_fmu2(build_project_fmu: Callable[[str, int], Path]) -> Path:
    """The 20-tray binary column, FMI 2.0 (scalar names ``x[1]``..)."""
    return build_project_fmu("column", 2)


@pytest.fixture(scope="session")
def column_fmu3(build_project_fmu: Callable[[str, int], Path]) -> Path:
    """The 20-tray binary column, FMI 3.0 (arrays ``x``, ``M``, ``Mvol``, ``Lvol``)."""
    return build_project_fmu("column", 3)
