"""What a trained KINet sees in an episode, on the episode's own entities and timelines.

world/camera/<cam>/image/keypoints   f_kp(I_k), one colour per keypoint, at every boundary k
world/camera/<cam>/image/edges       the graph's edges at boundary k, opacity = edge probability
world/camera/<cam>/image/predicted   x^_k+1 predicted from frame k and push k, shown at boundary k + 1
                                     beside the detected keypoints of that frame (smaller, labelled k')
model/<cam>/reconstructed            I^_k rendered from I_0 and f_kp(I_k)
model/<cam>/predicted                the frame rendered from I_0 and x^_k, at boundary k (k >= 1)
"""

from __future__ import annotations

import numpy as np

from kinet_manip.learn.inference import EpisodePredictions
from kinet_manip.viz.rerun_common import RERUN_PIXEL_OFFSET, keypoint_colours, rerun_module, set_time


def log_predictions(pred: EpisodePredictions, image_times: np.ndarray, rec, root: str) -> None:
    """Keypoints, edges, predictions and rendered frames of one episode under `root` (see the module doc)."""
    rr = rerun_module()
    image = f"{root}/world/camera/{pred.camera}/image"
    model = f"{root}/model/{pred.camera}"
    k = pred.keypoints.shape[1]
    colours = keypoint_colours(k)
    pairs = [(i, j) for i in range(k) for j in range(i + 1, k)]
    for step, t_ns in enumerate(image_times):
        set_time(rec, int(t_ns), step)
        kp = pred.keypoints[step] + RERUN_PIXEL_OFFSET
        rec.log(f"{image}/keypoints", rr.Points2D(kp, colors=colours, radii=1.2, labels=[f"k{i}" for i in range(k)]))
        rec.log(f"{model}/reconstructed", rr.Image(pred.reconstructed[step]))
        if step < len(pred.edge_prob):
            z = np.maximum(pred.edge_prob[step], pred.edge_prob[step].T)
            strips = [np.stack([kp[i], kp[j]]) for i, j in pairs]
            alpha = [int(round(255 * z[i, j])) for i, j in pairs]
            rec.log(
                f"{image}/edges",
                rr.LineStrips2D(
                    strips,
                    colors=[(255, 255, 255, a) for a in alpha],
                    radii=0.3,
                    labels=[f"{z[i, j]:.2f}" for i, j in pairs],
                ),
            )
        else:
            rec.log(f"{image}/edges", rr.LineStrips2D(np.zeros((0, 2, 2))))
        if step >= 1:
            rec.log(
                f"{image}/predicted",
                rr.Points2D(
                    pred.predicted[step - 1] + RERUN_PIXEL_OFFSET,
                    colors=colours // 2 + 127,
                    radii=0.7,
                    labels=[f"k{i}'" for i in range(k)],
                ),
            )
            rec.log(f"{model}/predicted", rr.Image(pred.predicted_frames[step - 1]))
        else:
            rec.log(f"{image}/predicted", rr.Points2D(np.zeros((0, 2))))


def model_views(root: str, camera: str) -> list:
    """Blueprint views of the rendered frames, to sit beside the camera views."""
    rrb = rerun_module().blueprint
    return [
        rrb.Spatial2DView(origin=f"{root}/model/{camera}/reconstructed", name="reconstructed"),
        rrb.Spatial2DView(origin=f"{root}/model/{camera}/predicted", name="predicted"),
    ]
