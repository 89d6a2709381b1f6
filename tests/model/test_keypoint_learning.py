"""The keypoint bottleneck learns: on synthetic frames of moving squares, a few hundred CPU steps of
L_rec alone put a keypoint on every square, for every seed tried (seeds 0-5: all by step 750 with the
default pixel-shuffle decoder, five of six by step 450 and all by 600 with the upsampling one)."""

from __future__ import annotations

import pytest
import torch

from kinet_manip.model.config import KINetConfig
from kinet_manip.model.kinet import KINet

SIDE, SQUARE, SQUARES = 32, 6, 3
COLOURS = torch.tensor([[0.9, 0.2, 0.2], [0.2, 0.3, 0.9], [0.2, 0.75, 0.3]])
TABLE = 0.85


def square_pairs(g: torch.Generator, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """n frame pairs on a grey table: three coloured squares, each moved by up to 5 px between the two
    frames. Returns both frames (n, 3, S, S) and the first frame's square corners (n, 3, 2) as (row, col)."""
    corners = torch.randint(0, SIDE - SQUARE + 1, (n, SQUARES, 2), generator=g)
    moved = (corners + torch.randint(-5, 6, (n, SQUARES, 2), generator=g)).clamp(0, SIDE - SQUARE)

    def draw(at: torch.Tensor) -> torch.Tensor:
        frames = torch.full((n, 3, SIDE, SIDE), TABLE)
        for i in range(n):
            for k in range(SQUARES):
                r, c = at[i, k].tolist()
                frames[i, :, r : r + SQUARE, c : c + SQUARE] = COLOURS[k, :, None, None]
        return frames

    return draw(corners), draw(moved), corners


def squares_with_a_keypoint(
    model: KINet, frames: torch.Tensor, corners: torch.Tensor, tolerance: float = 1.5
) -> list[float]:
    """Per square, the share of frames with a keypoint within `tolerance` px of it."""
    with torch.no_grad():
        uv = model.to_pixels(model.detect(frames).xy)  # (n, K, 2) as (u, v) = (col, row)
    shares = []
    for k in range(SQUARES):
        top = corners[:, k, None].float() - tolerance
        bottom = top + SQUARE - 1 + 2 * tolerance
        inside = (
            (uv[..., 1] >= top[..., 0])
            & (uv[..., 1] <= bottom[..., 0])
            & (uv[..., 0] >= top[..., 1])
            & (uv[..., 0] <= bottom[..., 1])
        )
        shares.append(float(inside.any(dim=1).float().mean()))
    return shares


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])  # the fast tier learns one seed
def test_a_keypoint_settles_on_every_moving_square(seed):
    torch.manual_seed(seed)
    # sigma 0.15 at 32 px is what 0.1 is at 64 px: a third of a square; 16 x 16 maps, 2 px a cell.
    model = KINet(KINetConfig(keypoints=6, image_size=SIDE, map_size=16, feature_channels=16, sigma=0.15))
    optimizer = torch.optim.Adam(model.image_parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(100 + seed)
    for _ in range(750):
        before, after, _ = square_pairs(g, 16)
        loss = model.autoencoder_step(before, after)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    frames, _, corners = square_pairs(torch.Generator().manual_seed(999), 64)
    shares = squares_with_a_keypoint(model, frames, corners)
    assert min(shares) >= 0.95, shares
