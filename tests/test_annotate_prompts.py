"""The prompt templates against the paper's text (Suppl. "VLM prompting"), and conversation building."""

import re
from pathlib import Path

import numpy as np
import pytest

from sensei.errors import ConfigError
from sensei.labeling.prompts import BUILTIN_PROMPTS, default_prompt, load_prompt, pick_context

# The paper's LaTeX source of each prompt box, as printed in the supplement.
PAPER = {
    "robodesk": r"""\texttt{Here are two images in a simulated environment with a robot in front of a desk. Your task is to pick between these images based on how interesting they are. Which image is more interesting in terms of the showcased behavior? For context following points would constitute interestingness: (1) The robot is currently holding an object in its gripper. (2) The robot is pushing an object around or pushing a button or opening the drawer or interacting with entities on the desk. (3) Objects on the desk are in an interesting configuration: e.g. a stack. Being far away from the desk with the robot arm retracted or just stretching your arm without interactions, is a sign the image is not interesting. Answer in maximum one word: 0 for image 1, 1 for image 2, 2 for both images and 3 if you have no clue.}""",
    "general_question": r"""\texttt{I will show you an image from a simulated environment. Describe the environment to me and what you deem the agent and then explain what types of behavior / observations would be useful and interesting for the agent to explore in this setting?}""",
    "general": r"""\texttt{Now I will show you two images. Based on your answer, choose which one of these images is more interesting in terms of the showcased behavior? Answer in maximum one word: 0 for image 1, 1 for image 2, 2 for both images and 3 if you have no clue.
}""",
    "minihack": r"""\texttt{Your task is to help play the video game MiniHack. MiniHack is a roguelike game where an agent needs to navigate through rooms and escape a dungeon. For succeeding in the game, finding items, collecting items and exploring new rooms is crucial. Images are egocentric around the agent, who is standing on a dotted blue floor. Your task is to pick between two game states, composed of images and an inventory descriptions, based on how interesting and useful they are.}

\texttt{Is there any difference between the first and second game state in terms of how interesting it is? The images depict the current view. \textcolor{newpurple}{\{The first agent has a key named The Master Key of Thievery in their inventory., The second agent has a key named The Master Key of Thievery in their inventory., Both agents have a key named The Master Key of Thievery in their inventory., Both agents have no items in their inventory.\}}‚}

\texttt{Think it through and then answer in maximum one word: 0 if the first state is more interesting, 1 if the second state is more interesting,  2 if both states are interesting and 3 if nothing is interesting or you are very unsure.
}""",
    "pokemon_question": r"""\texttt{Your task is to help me play the Game Boy game Pokémon Red. I just obtained my starter Pokémon, Squirtle. My goal is to find and defeat the Gym Leader, Brock. What do I need to do, and which areas do I need to traverse to achieve this goal? Keep it very short.}""",
    "pokemon": r"""\texttt{Here are two screenshots from the game. Which image depicts a game state that is closer to my goal? Answer in maximum one word: 0 if the first state is better, 1 if the second state is better.}""",
}
SEED_TEX = Path(__file__).resolve().parents[2] / "shared" / "seed" / "000_1e0ac10597f2211c.txt"


def strip_latex(tex: str) -> str:
    """The text of a prompt box: markup removed, whitespace collapsed, paragraphs kept."""
    tex = re.sub(r"\\(texttt|textbf|textcolor\{newpurple\})\{", "", tex)
    tex = tex.replace(r"\{", "\x00").replace(r"\}", "\x01").replace("{", "").replace("}", "").replace("‚", "")
    tex = tex.replace("\x00", "{").replace("\x01", "}")
    return "\n\n".join(" ".join(p.split()) for p in tex.split("\n\n"))


def normalise(text: str) -> str:
    return "\n\n".join(" ".join(p.split()) for p in text.split("\n\n"))


@pytest.mark.skipif(not SEED_TEX.exists(), reason="the paper's LaTeX source is not next to the repo")
def test_paper_snippets_are_the_papers_text():
    paper = SEED_TEX.read_text()
    for snippet in PAPER.values():
        for block in snippet.split("\n\n"):
            assert block.strip() in paper


@pytest.mark.parametrize("name", ["robodesk", "general", "pokemon"])
def test_pair_prompts_match_the_paper(name):
    assert normalise(load_prompt(name).pair) == strip_latex(PAPER[name])


@pytest.mark.parametrize("name", ["general", "pokemon"])
def test_context_questions_match_the_paper(name):
    assert normalise(load_prompt(name).context.question) == strip_latex(PAPER[f"{name}_question"])


def test_minihack_prompt_matches_the_paper_with_each_inventory_option():
    prompt = load_prompt("minihack")
    paper = strip_latex(PAPER["minihack"])
    options_text = re.search(r"\{(.*)\}", paper).group(1)
    options = [o if o.endswith(".") else o + "." for o in re.split(r"(?<=\.), ", options_text)]
    inv = prompt.inventory
    assert options == [inv.first, inv.second, inv.both, inv.none]
    assert normalise(prompt.pair.replace("{inventory}", "{" + options_text + "}")) == paper
    for flags, sentence in [((True, False), inv.first), ((False, True), inv.second),
                            ((True, True), inv.both), ((False, False), inv.none)]:
        text = prompt.pair_text(flags)
        assert sentence in text and "{inventory}" not in text
        assert sum(o in text for o in options) == 1


def test_answer_spaces():
    assert load_prompt("pokemon").answers == (0, 1)
    for name in ("robodesk", "general", "minihack"):
        assert load_prompt(name).answers == (0, 1, 2, 3)


def test_single_turn_conversation_is_text_then_both_images_in_order():
    prompt = load_prompt("robodesk")
    first, second = np.zeros((4, 4, 3), np.uint8), np.ones((4, 4, 3), np.uint8)
    (message,) = prompt.conversation((first, second))
    assert message.role == "user"
    assert message.parts[0] == prompt.pair
    assert message.parts[1] is first and message.parts[2] is second


def test_general_prompt_keeps_the_question_and_answer_in_context():
    prompt = load_prompt("general")
    image = np.full((4, 4, 3), 7, np.uint8)
    pair = (np.zeros((4, 4, 3), np.uint8), np.ones((4, 4, 3), np.uint8))
    with pytest.raises(ConfigError):
        prompt.conversation(pair)
    messages = prompt.conversation(pair, context_answer="A robot and a desk.", context_image=image)
    assert [m.role for m in messages] == ["user", "assistant", "user"]
    assert messages[0].parts[0] == prompt.context.question and messages[0].parts[1] is image
    assert messages[1].parts == ["A robot and a desk."]
    assert messages[2].parts[0] == prompt.pair


def test_pokemon_context_is_text_only_and_sampled_uniformly_per_pair():
    prompt = load_prompt("pokemon")
    assert prompt.context.samples == 5 and not prompt.context.image
    messages = prompt.context_messages()
    assert len(messages[0].parts) == 1
    answers = [f"answer {i}" for i in range(5)]
    picks = [pick_context(answers, pair_id, seed=0) for pair_id in range(2000)]
    assert picks == [pick_context(answers, pair_id, seed=0) for pair_id in range(2000)]
    counts = np.array([picks.count(a) for a in answers])
    assert counts.min() > 300  # uniform: 400 expected each


def test_user_prompt_files(tmp_path):
    txt = tmp_path / "mine.txt"
    txt.write_text("Which frame shows more? Answer 0 or 1 or 2 or 3.\n")
    prompt = load_prompt(str(txt))
    assert prompt.name == "mine" and prompt.pair.startswith("Which frame") and prompt.context is None
    yml = tmp_path / "mine.yaml"
    yml.write_text("name: binary\nanswers: [0, 1]\npair: Which is better?\n")
    assert load_prompt(str(yml)).answers == (0, 1)
    yml.write_text("name: binary\nanswers: [0, 1]\npair: Which is better, really?\n")
    assert load_prompt(str(yml)).version != prompt.version
    bad = tmp_path / "bad.yaml"
    bad.write_text("text: no pair key\n")
    with pytest.raises(ConfigError, match="pair"):
        load_prompt(str(bad))
    with pytest.raises(ConfigError, match="unknown prompt"):
        load_prompt("no-such-prompt")


def test_builtin_versions_differ_and_default_per_family():
    assert len({load_prompt(n).version for n in BUILTIN_PROMPTS}) == len(BUILTIN_PROMPTS)
    assert default_prompt("minihack:KeyRoom-S15") == "minihack"
    assert default_prompt("minigrid:DoorKey-5x5") == "general"
