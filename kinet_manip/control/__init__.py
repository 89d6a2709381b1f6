"""Arm control: mink IK, the push primitive and the random-push policy."""
