"""The Bradley-Terry preference loss: soft targets for ties, unknowns dropped, canonical order."""

import math

import torch

from sensei.motif.train import pair_accuracy, preference_loss, preference_targets


def test_targets_map_labels_to_the_probability_that_a_is_preferred():
    target, keep = preference_targets(torch.tensor([0, 1, 2, 3]))
    assert target[:3].tolist() == [1.0, 0.0, 0.5]
    assert keep.tolist() == [True, True, True, False]


def test_loss_is_the_cross_entropy_of_sigmoid_of_the_reward_difference():
    reward_a, reward_b = torch.tensor([2.0, 0.5]), torch.tensor([1.0, 1.5])
    loss = preference_loss(reward_a, reward_b, torch.tensor([0, 1]))
    p_a = torch.sigmoid(reward_a - reward_b)
    expected = -(math.log(p_a[0]) + math.log(1 - p_a[1])) / 2
    assert math.isclose(float(loss), expected, rel_tol=1e-6)


def test_a_tie_pulls_both_rewards_together_and_is_stationary_when_equal():
    reward_a = torch.tensor([3.0, 1.0], requires_grad=True)
    reward_b = torch.tensor([1.0, 1.0], requires_grad=True)
    preference_loss(reward_a, reward_b, torch.tensor([2, 2])).backward()
    assert reward_a.grad[0] > 0 and reward_b.grad[0] < 0  # descending moves a down, b up
    assert reward_a.grad[1] == 0 and reward_b.grad[1] == 0
    # The minimum of a tie's loss is log 2 (a coin flip), reached at equal rewards.
    tie_loss = preference_loss(torch.tensor([1.0]), torch.tensor([1.0]), torch.tensor([2]))
    assert math.isclose(float(tie_loss), math.log(2), rel_tol=1e-6)


def test_unknown_labels_contribute_nothing():
    reward_a = torch.tensor([0.3, -2.0, 5.0], requires_grad=True)
    reward_b = torch.tensor([0.1, 4.0, -1.0], requires_grad=True)
    loss = preference_loss(reward_a, reward_b, torch.tensor([0, 3, 3]))
    loss.backward()
    alone = preference_loss(torch.tensor([0.3]), torch.tensor([0.1]), torch.tensor([0]))
    assert math.isclose(float(loss.detach()), float(alone), rel_tol=1e-6)
    assert reward_a.grad[1:].abs().sum() == 0 and reward_b.grad[1:].abs().sum() == 0


def test_a_batch_of_only_unknowns_gives_zero_loss_and_zero_gradient():
    reward_a = torch.tensor([1.0, 2.0], requires_grad=True)
    loss = preference_loss(reward_a, torch.tensor([0.0, 0.0]), torch.tensor([3, 3]))
    loss.backward()
    assert float(loss.detach()) == 0.0 and not torch.isnan(reward_a.grad).any() and reward_a.grad.abs().sum() == 0


def test_loss_reads_the_canonical_label_about_a_and_b():
    reward_a, reward_b = torch.tensor([2.0]), torch.tensor([-1.0])
    right = preference_loss(reward_a, reward_b, torch.tensor([0]))
    wrong = preference_loss(reward_a, reward_b, torch.tensor([1]))
    assert right < 0.1 < wrong
    # Presenting b first is undone in the label, so swapping (a, b) must flip the label.
    assert math.isclose(float(preference_loss(reward_b, reward_a, torch.tensor([1]))), float(right), rel_tol=1e-6)


def test_accuracy_counts_only_decided_pairs():
    reward_a = torch.tensor([1.0, 0.0, 5.0, 2.0])
    reward_b = torch.tensor([0.0, 1.0, 0.0, 0.0])
    assert pair_accuracy(reward_a, reward_b, torch.tensor([0, 0, 2, 3])) == 0.5
    assert math.isnan(pair_accuracy(reward_a, reward_b, torch.tensor([2, 2, 3, 3])))
