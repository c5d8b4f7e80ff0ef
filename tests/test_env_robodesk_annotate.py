"""Two-view annotation on real Robodesk pairs: the right and left cameras, with the oracle and with a
local OpenAI-compatible server asking each view its own model (the paper's Robodesk labels)."""

import pytest

pytest.importorskip("robodesk")

import sensei  # noqa: E402
from fake_vlm_server import FakeVLMServer, ServerState  # noqa: E402
from sensei.labeling.store import LabelStore  # noqa: E402


@pytest.fixture(scope="module")
def desk_run(tmp_path_factory):
    """A short random Robodesk run whose every step keeps both 224x224 camera frames."""
    run_dir = tmp_path_factory.mktemp("desk")
    cfg = sensei.load_config("debug", ["env.id=robodesk:desk", "env.max_steps=12", "run.progress=false",
                                       "replay.frame_every=1"])
    assert sensei.train(run_dir, cfg, behavior="random", steps=36).env_steps == 36
    return run_dir


def test_two_view_oracle_labels_robodesk_pairs(desk_run):
    result = sensei.annotate(desk_run, annotator="oracle", job="oracle2", pairs=20, views=["right", "left"],
                             progress=False)
    assert result.done + result.invalid == 20 and result.pending == 0 and result.done > 0
    with LabelStore(result.store) as store:
        assert store.meta()["views"] == '["right", "left"]'


def test_two_view_labels_from_a_local_server_with_one_model_per_view(desk_run, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    server = FakeVLMServer(ServerState()).start()
    try:
        result = sensei.annotate(desk_run, annotator="openai", job="vlm2", pairs=12, views=["right", "left"],
                                 model="right=gpt-4-turbo,left=gpt-4o", base_url=server.base_url,
                                 prompt="robodesk", concurrency=4, progress=False)
        log = list(server.state.log)
    finally:
        server.stop()
    assert result.done + result.invalid == 12 and result.pending == 0 and result.failed == 0
    assert {r["model"] for r in log} == {"gpt-4-turbo", "gpt-4o"}
    assert len(log) == 24  # one request per pair and view
    with LabelStore(result.store) as store:
        assert store.models() == {"right": "gpt-4-turbo", "left": "gpt-4o"}
