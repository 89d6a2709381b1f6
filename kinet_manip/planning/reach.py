"""Where in the image an object can still be pushed back from, as the robot knows its workspace.

The arm pushes only inside its push region (sim/workspace.PUSH_REGION), and a push starts behind the
object it moves, so an object pushed out to the region's edge, or past it, can no longer be pushed back
towards the middle: every push that would start behind it starts outside the region. Objects start and
have their goals inside the region shrunk by OBJECT_MARGIN. The robot knows that region and its camera,
so it can see where the region lies in its image, and how far any pixel lies beyond it. Nothing here
reads an object's pose or shape.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage
from torch.nn import functional as F

from kinet_manip.data.camera import PinholeCamera
from kinet_manip.data.table import TABLE_TOP_Z, Region
from kinet_manip.errors import ConfigError


class Reach:
    """A map over an image_size x image_size view of how far (normalised image units, as keypoints)
    each point lies beyond `region` on the table plane, seen through `camera`; 0 inside."""

    def __init__(self, camera: PinholeCamera, region: Region, image_size: int) -> None:
        if image_size < 2:
            raise ConfigError(f"image_size must be at least 2, got {image_size}")
        u, v = np.meshgrid(np.arange(image_size, dtype=float), np.arange(image_size, dtype=float))
        points = camera.pixel_to_plane(np.stack([u, v], axis=-1).reshape(-1, 2), TABLE_TOP_Z)
        inside = region.inside(points[:, :2]).reshape(image_size, image_size)
        if not inside.any():
            raise ConfigError(f"the region {region} lies nowhere in the camera's {image_size} px view")
        beyond_px = ndimage.distance_transform_edt(~inside)
        self.map = torch.from_numpy(beyond_px * 2.0 / (image_size - 1)).float()  # pixels to normalised units

    def beyond(self, xy: torch.Tensor) -> torch.Tensor:
        """(...) how far points xy (..., 2), normalised (x, y) in [-1, 1], lie beyond the region
        (bilinear between pixel centres; points outside the image read the image's edge)."""
        grid = xy.reshape(1, -1, 1, 2).to(self.map.device, torch.float32)
        values = F.grid_sample(self.map[None, None], grid, mode="bilinear", padding_mode="border", align_corners=True)
        return values.reshape(xy.shape[:-1]).to(xy.dtype)

    def to(self, device: torch.device) -> Reach:
        self.map = self.map.to(device)
        return self
