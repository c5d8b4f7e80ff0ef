import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True, scope="session")
def _torch_threads():
    """Tests run with SENSEI_TEST_THREADS torch threads (default 2)."""
    import torch

    torch.set_num_threads(int(os.environ.get("SENSEI_TEST_THREADS", "2")))
    yield
