"""Shared fixtures: the project's shared data (../../shared/data from the repository root) and
fast_cody, both required where CI says so (ROMFLEX_REQUIRE_SHARED_DATA=1), skipped otherwise."""

import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "data"


def required() -> bool:
    return os.environ.get("ROMFLEX_REQUIRE_SHARED_DATA", "0") != "0"


def need(path: pathlib.Path) -> pathlib.Path:
    if path.exists():
        return path
    if required():
        pytest.fail(f"{path} not present, and ROMFLEX_REQUIRE_SHARED_DATA says it must be")
    pytest.skip(f"{path} not present")


@pytest.fixture(scope="session")
def fish_mesh():
    import romflex

    return romflex.read_mesh(need(SHARED / "cd_fish" / "cd_fish.msh"))
