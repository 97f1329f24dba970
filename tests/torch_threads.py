"""``one_torch_thread``: a module-scoped autouse fixture that runs torch on one intra-op thread.

The torch references of the parity tests are tiny networks: their ops are too small to gain from
several threads, and with one pytest worker per core torch's thread pool oversubscribes the
machine, where its waiting threads spin: the same forward pass then costs several times the CPU.
A module imports the fixture (``from tests.torch_threads import one_torch_thread``) to use it;
the previous thread count is restored after the module."""

import pytest


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """torch.set_num_threads(1) for the tests of the importing module."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
