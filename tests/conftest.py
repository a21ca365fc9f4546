"""Shared fixtures: models are built once per session (they are immutable)."""
import pytest

from ssmm_core.engine import model as M


@pytest.fixture(scope="session")
def cat():
    return M.cat262c()


@pytest.fixture(scope="session")
def three_link():
    return M.three_link_arm_machine(load_mass=400.0)


def pytest_collection_modifyitems(items):
    """A test that needs the FMUs (the session fixtures ``fmus``, ``fmu_dir``, ``fmus3`` of fmu_helpers)
    is slow: building them takes tens of seconds before the first such test runs. So
    ``-m "not slow"`` is the physics and the harness logic alone."""
    for item in items:
        if {"fmus", "fmu_dir", "fmus3"} & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
