"""KINet: keypoint detector, reconstruction, keypoint graph, probabilistic Interaction Network, losses.

Knows nothing of robosuite; imports torch.
"""
