"""Fixtures shared across the test folders."""

import pytest


@pytest.fixture(scope="module")
def torch_one_thread():
    """One torch thread for a module: two cores are shared by the xdist workers, and oversubscribed
    OpenMP threads only spin."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
