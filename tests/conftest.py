"""Fixtures shared by the test modules."""

import pytest
import torch


@pytest.fixture
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)  # Warp's CPU kernels and torch's thread pool contend on 2 cores
    yield
    torch.set_num_threads(previous)
