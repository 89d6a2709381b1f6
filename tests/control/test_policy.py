"""The random-push policy: pushes start behind an object, clear of the others, inside the region."""

from __future__ import annotations

import numpy as np

from kinet_manip.control.policy import PUSHER_RADIUS, RandomPushPolicy
from kinet_manip.sim.workspace import PUSH_REGION


def test_random_pushes_respect_the_policy(three_blocks):
    world, _ = three_blocks
    policy, rng = RandomPushPolicy(), np.random.default_rng(0)
    poses = world.object_poses()
    centres = poses[:, :2]
    radii = np.array([s.footprint_radius for s in world.objects])
    through_an_object = 0
    for _ in range(300):
        push = policy.sample(rng, world.objects, poses)
        assert PUSH_REGION.contains(push.start) and PUSH_REGION.contains(push.end)
        assert policy.min_length / 2 <= push.length <= policy.max_length + 1e-9
        # the start never lies on an object
        assert np.all(np.linalg.norm(centres - push.start, axis=1) >= radii + PUSHER_RADIUS - 1e-9)
        # and the push heads at an object's centre within a few noise widths
        d = (push.end - push.start) / push.length
        to_centres = centres - push.start
        along = to_centres @ d
        across = np.abs(to_centres[:, 0] * d[1] - to_centres[:, 1] * d[0])
        if np.any((along > 0) & (across < radii)):
            through_an_object += 1
    assert through_an_object >= 270


def test_policy_is_seeded(three_blocks):
    world, _ = three_blocks
    poses = world.object_poses()
    a = [RandomPushPolicy().sample(np.random.default_rng(3), world.objects, poses) for _ in range(2)]
    assert np.array_equal(a[0].start, a[1].start) and np.array_equal(a[0].end, a[1].end)
