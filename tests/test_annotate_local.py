"""The transformers annotator with a tiny randomly initialised LLaVA the test builds (no download)."""

import sqlite3

import pytest

from fake_vlm_server import make_run
from sensei.cli import main
from sensei.rundir import label_store_path

transformers = pytest.importorskip("transformers")
tokenizers = pytest.importorskip("tokenizers")

# "1" has id 0: a model whose output layer is zero gives all tokens equal logits, and greedy
# decoding then picks id 0, so that model always answers "1".
WORDS = ["1", "0", "2", "3", "<unk>", "<pad>", "<s>", "</s>", "<image>", "USER:", "ASSISTANT:", "the", "robot"]
CHAT_TEMPLATE = (
    "{% for m in messages %}{{ 'USER: ' if m['role'] == 'user' else 'ASSISTANT: ' }}"
    "{% for c in m['content'] %}{% if c['type'] == 'image' %}<image> {% else %}{{ c['text'] }} {% endif %}"
    "{% endfor %}{% endfor %}{% if add_generation_prompt %}ASSISTANT:{% endif %}")


def build_tiny_llava(folder, zero_output: bool) -> None:
    import torch
    from transformers import (
        CLIPImageProcessor,
        CLIPVisionConfig,
        LlamaConfig,
        LlavaConfig,
        LlavaForConditionalGeneration,
        LlavaProcessor,
        PreTrainedTokenizerFast,
    )

    vocab = {w: i for i, w in enumerate(WORDS)}
    backend = tokenizers.Tokenizer(tokenizers.models.WordLevel(vocab=vocab, unk_token="<unk>"))
    backend.pre_tokenizer = tokenizers.pre_tokenizers.WhitespaceSplit()
    tokenizer = PreTrainedTokenizerFast(tokenizer_object=backend, unk_token="<unk>", pad_token="<pad>",
                                        bos_token="<s>", eos_token="</s>")
    tokenizer.add_tokens(["<image>"], special_tokens=True)  # the processor repeats it without spaces
    image_processor = CLIPImageProcessor(size={"shortest_edge": 16}, crop_size={"height": 16, "width": 16})
    processor = LlavaProcessor(image_processor=image_processor, tokenizer=tokenizer, patch_size=8,
                               vision_feature_select_strategy="default", chat_template=CHAT_TEMPLATE,
                               num_additional_image_tokens=1)
    config = LlavaConfig(
        vision_config=CLIPVisionConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1,
                                       num_attention_heads=2, image_size=16, patch_size=8),
        text_config=LlamaConfig(vocab_size=len(WORDS), hidden_size=16, intermediate_size=32, num_hidden_layers=1,
                                num_attention_heads=2, num_key_value_heads=2, max_position_embeddings=2048,
                                pad_token_id=vocab["<pad>"], bos_token_id=vocab["<s>"],
                                eos_token_id=vocab["</s>"], tie_word_embeddings=False),
        image_token_index=vocab["<image>"], vision_feature_select_strategy="default", vision_feature_layer=-1)
    torch.manual_seed(0)
    model = LlavaForConditionalGeneration(config)
    if zero_output:
        with torch.no_grad():
            model.get_output_embeddings().weight.zero_()
    model.save_pretrained(folder)
    processor.save_pretrained(folder)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("run")
    make_run(path, episodes=4)
    return path


def test_local_model_answers_and_labels_are_stored(run_dir, tmp_path):
    build_tiny_llava(tmp_path / "vlm", zero_output=True)
    assert main(["annotate", str(run_dir), "--annotator", "transformers", "--model-path", str(tmp_path / "vlm"),
                 "--device", "cpu", "--prompt", "robodesk", "--pairs", "6", "--max-tokens", "1",
                 "--temperature", "0", "--no-progress", "--job", "local"]) == 0
    db = sqlite3.connect(label_store_path(run_dir, "local"))
    rows = db.execute("SELECT status, label, swapped FROM pairs").fetchall()
    requests = db.execute("SELECT answer, raw, prompt_tokens, completion_tokens FROM requests").fetchall()
    meta = dict(db.execute("SELECT key, value FROM meta"))
    assert len(rows) == 6 and meta["annotator"] == "transformers" and meta["model"] == "vlm"
    # The model always says "1" (the second image shown): canonical label b unless b was shown first.
    assert all(status == "done" and label == (0 if swapped else 1) for status, label, swapped in rows)
    assert all(answer == 1 and raw == "1" and completion == 1 and prompt > 20
               for answer, raw, prompt, completion in requests)


def test_random_local_model_replies_are_kept_raw(run_dir, tmp_path):
    build_tiny_llava(tmp_path / "vlm", zero_output=False)
    rc = main(["annotate", str(run_dir), "--annotator", "transformers", "--model-path", str(tmp_path / "vlm"),
               "--device", "cpu", "--prompt", "general", "--pairs", "4", "--max-tokens", "3",
               "--no-progress", "--job", "random"])
    assert rc in (0, 2)  # 2: most replies gave no answer, so the job stopped and left those pairs re-askable
    db = sqlite3.connect(label_store_path(run_dir, "random"))
    statuses = [s for (s,) in db.execute("SELECT status FROM pairs")]
    assert len(statuses) == 4 and ("pending" in statuses) == (rc == 2)
    for answer, raw, error in db.execute("SELECT answer, raw, error FROM requests"):
        assert raw and (answer is None) == (error in ("unparseable", "unparseable, re-asked"))
    assert "context" in dict(db.execute("SELECT key, value FROM meta"))  # the multi-turn first turn


def test_missing_model_folder_is_a_clear_error(run_dir, tmp_path, capsys):
    assert main(["annotate", str(run_dir), "--annotator", "transformers", "--model-path",
                 str(tmp_path / "nothing"), "--pairs", "2", "--no-progress"]) == 2
    assert "model-path" in capsys.readouterr().err
