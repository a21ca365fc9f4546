"""Shared fixtures: models are built once per session (they are immutable)."""
import pytest

from ssmm_core import model as M


@pytest.fixture(scope="session")
def cat():
    return M.cat262c()


@pytest.fixture(scope="session")
def three_link():
    return M.three_link_arm_machine(load_mass=400.0)
