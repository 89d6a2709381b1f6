"""Where things are: the region every arm pushes in and where objects may start, on the table of
data.table (world coordinates in metres)."""

from __future__ import annotations

from kinet_manip.data.table import Region

# Pushes start and end in this rectangle: the Sawyer (base at x = -0.56) reaches all of it with
# the gripper pointing down, and both cameras see all of it.
PUSH_REGION = Region(x_min=-0.22, x_max=0.12, y_min=-0.19, y_max=0.19)
# Object centres are sampled this far inside the push region so a push can start behind them.
OBJECT_MARGIN = 0.03
# A push may start this far outside the push region (it ends inside): a push starts behind the object it
# moves, so without it an object knocked to the region's edge could never be pushed back. The top camera
# sees the table 5-7 cm beyond the push region; behind an object at the view's edge a start lies beyond
# what the camera sees, and the arm feels its way down there (control/pusher.py). 14 cm covers every start
# the planners' sampler makes behind a keypoint in the image (up to 9 px beyond it: x 0.254 m and
# y +-0.304 m in the top view). The Sawyer reaches all of it but a patch beside its base (its own body);
# an arm that cannot reach a start refuses that push.
START_MARGIN = 0.14
START_REGION = PUSH_REGION.shrink(-START_MARGIN)
# How tall an arena's objects can stand as they rest: what a robot is told about its workspace, and all
# that a planner's push clears between pushes (it knows neither the objects' poses nor their shapes).
# Blocks are at most 5 cm tall (sim/objects.py); YCB objects at most as tall as the default draw allows
# (sim/ycb.py), which keeps below the gripper's palm while it pushes.
OBJECT_HEIGHT_BOUND = {"blocks": 0.05, "ycb": 0.058}
