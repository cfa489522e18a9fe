import pytest


@pytest.fixture(scope="session")
def taichi_arch():
    """Initialise Taichi once for the whole test session (CPU backend)."""
    from engine.backend import init_taichi

    return init_taichi("cpu")
