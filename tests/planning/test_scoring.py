"""The keypoint score's distance, with and without a predicted std."""

from __future__ import annotations

import torch

from kinet_manip.model.interaction import Prediction
from kinet_manip.planning.scoring import expected_distance


def _prediction(xy: torch.Tensor, log_std: torch.Tensor | None) -> Prediction:
    return Prediction(
        xy, torch.zeros(*xy.shape[:2], 4), torch.zeros(xy.shape[0], xy.shape[1], xy.shape[1]), torch.zeros(()), log_std
    )


def test_without_a_std_it_is_the_distance_to_the_goal_keypoints():
    xy = torch.tensor([[[0.3, 0.0], [0.0, 0.0], [0.5, 0.5]]])
    goal = torch.tensor([[[0.0, 0.4], [0.5, 0.5]]])
    d = expected_distance(_prediction(xy, None), torch.tensor([0, 2]), goal)
    assert torch.allclose(d, torch.tensor([[0.5, 0.0]]))


def test_with_a_std_an_uncertain_push_costs_more_than_a_sure_one_with_the_same_mean():
    xy = torch.tensor([[[0.3, 0.0]], [[0.3, 0.0]]])
    goal = torch.tensor([[[0.0, 0.4]]])
    log_std = torch.log(torch.tensor([[1e-3], [0.2]]))
    d = expected_distance(_prediction(xy, log_std), torch.tensor([0]), goal)
    assert abs(float(d[0, 0]) - 0.5) < 1e-4
    assert abs(float(d[1, 0]) - (0.25 + 2 * 0.04) ** 0.5) < 1e-5
    # the root of the expected squared distance, which Monte Carlo agrees with
    samples = xy[1] + 0.2 * torch.randn(200_000, 1, 2, generator=torch.Generator().manual_seed(0))
    assert abs(float(((samples - goal[0]) ** 2).sum(-1).mean().sqrt()) - float(d[1, 0])) < 2e-3
