"""The paper's baselines (section 4.2), each in its own module and registered in model/registry.py:

    forw     conv encoder of the image, action-conditioned forward model in feature space (forw.py)
    forwinv  forw plus an inverse model trained jointly (forwinv.py)
    in       Interaction Network on ground-truth object positions and velocities (state_in.py)
    visin    the Interaction Network on features of crops centred on ground-truth objects (visin.py)

Unlike KINet they read object ground truth in training (forw and forwinv only through a position probe
on detached features, so their representation is learned from images and pushes alone). Every one
predicts each object's next position in image coordinates (`predict_objects`), scored with the same
metric (learn/metrics.py) as KINet's keypoints.
"""

from kinet_manip.model.baselines.common import BaselineModel
from kinet_manip.model.baselines.forw import Forw
from kinet_manip.model.baselines.forwinv import ForwInv
from kinet_manip.model.baselines.state_in import StateIN
from kinet_manip.model.baselines.visin import VisIN

__all__ = ["BaselineModel", "Forw", "ForwInv", "StateIN", "VisIN"]
