"""The strict one-word answer parser, with property-based tests on arbitrary text."""

import string

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sensei.labeling.parse import canonical_label, parse_answer

digits = st.sampled_from("0123")
decorations = st.sampled_from(["{}", " {} ", "**{}**", "{}.", "`{}`", "'{}'", "\"{}\"", "({})", "[{}]", "{}!",
                               "\n{}\n", "__{}__"])


@pytest.mark.parametrize("text, expected", [
    ("0", 0), ("1", 1), ("2", 2), ("3", 3), (" 1\n", 1), ("**1**", 1), ("1.", 1),
    ("The second image shows the robot holding a cube.\nAnswer: 1", 1),
    ("Reasoning about the inventory...\n\nFinal answer: **0**", 0),
    ("Thinking.\n**Answer:** 2", 2),
    ("Both show a key.\n3", 3),
])
def test_accepts_one_word_answers(text, expected):
    assert parse_answer(text) == expected


@pytest.mark.parametrize("text", [
    "", "   ", "Image 1", "I think 0 is more interesting than 1.", "0 or 1", "10", "1 1",
    "The answer is 1 because the gripper holds the block", "one", "-1", "1.5", "Answer: 4",
    "Answer: 1\nbut maybe 0 is better",
])
def test_rejects_anything_else(text):
    assert parse_answer(text) is None


def test_binary_prompt_rejects_both_and_no_clue():
    assert parse_answer("1", allowed=(0, 1)) == 1
    assert parse_answer("2", allowed=(0, 1)) is None
    assert parse_answer("3", allowed=(0, 1)) is None


@settings(max_examples=300, deadline=None)
@given(st.text())
def test_never_raises_and_answers_only_allowed_values(text):
    assert parse_answer(text) in (None, 0, 1, 2, 3)
    assert parse_answer(text, allowed=(0, 1)) in (None, 0, 1)


@settings(max_examples=300, deadline=None)
@given(digits, decorations)
def test_decorated_digit_is_read(digit, decoration):
    assert parse_answer(decoration.format(digit)) == int(digit)


@settings(max_examples=300, deadline=None)
@given(st.text(), digits, st.sampled_from(["Answer: {}", "answer {}", "Final answer: {}", "**Answer: {}**", "{}"]))
def test_reasoning_then_answer_line(reasoning, digit, line):
    assert parse_answer(f"{reasoning}\n{line.format(digit)}") == int(digit)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=string.ascii_letters + " ,;:-'\n", min_size=1), digits)
def test_digit_inside_a_sentence_is_not_an_answer(words, digit):
    # A digit between letters on the reply's last line is never taken: "contains 0" is not "answers 0".
    assert parse_answer(f"{words}x {digit} y{words}") is None


@settings(max_examples=100, deadline=None)
@given(st.text(alphabet=string.ascii_letters + string.punctuation + " \n"))
def test_text_without_digits_is_unparseable(text):
    assert parse_answer(text) is None


@pytest.mark.parametrize("answer, swapped, label", [(0, False, 0), (1, False, 1), (0, True, 1), (1, True, 0),
                                                    (2, True, 2), (3, True, 3)])
def test_canonical_label_undoes_the_presentation_order(answer, swapped, label):
    assert canonical_label(answer, swapped) == label
