import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True, scope="session")
def _torch_threads():
    """Tests run with SENSEI_TEST_THREADS torch threads (default 2)."""
    import torch

    torch.set_num_threads(int(os.environ.get("SENSEI_TEST_THREADS", "2")))
    yield


@pytest.fixture(autouse=True)
def _forget_registered_secrets():
    """A key a test registers for redaction is forgotten after it (redaction also removes pieces of a key,
    so a leftover test key could redact parts of another test's text)."""
    from sensei import errors

    before = set(errors._SECRETS)
    yield
    errors._SECRETS.intersection_update(before)
