import os

import pytest
import torch

# Keep the 2-core CI machine responsive: torch intra-op threads compete with MuJoCo threads.
os.environ.setdefault("OMP_NUM_THREADS", "2")


@pytest.fixture
def one_torch_thread():
    """Two cores shared with MuJoCo's threads: torch's spinning intra-op threads slow PPO runs ~10x."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
