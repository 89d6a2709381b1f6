"""Episodes in the Rerun viewer: cameras, images, push arrows, object boxes and the end effector.

    write_recording([Path("logs/collect/.../episode_000000.mcap")], Path("episode.rrd"))
    spawn_viewer([...])       # the same, streamed to a freshly spawned viewer

Entity paths under each episode's root (`episode` for log_episode, `episode_<i>` in write_recording):

    world                              right-handed, z up; an AnnotationContext for the segmentation ids
    world/camera/<cam>                 static Transform3D (optical frame in the world) + Pinhole (RDF)
    world/camera/<cam>/image           Image at every push boundary
    world/camera/<cam>/segmentation    SegmentationImage at every push boundary (0 table, i + 1 object_i, 255 robot)
    world/camera/<cam>/image/push      Arrows2D of the push attempts from the current boundary (green executed,
                                       red rejected)
    world/push                         the same attempts as Arrows3D on the table
    world/robot_base                   static Transform3D, its axes a static TransformAxes3D
    world/objects/object_<i>           Transform3D over time + a static Boxes3D of its bounding-box size and colour,
                                       centred on the body origin (exact for cuboids, a hull for the other kinds)
    world/ee                           Transform3D over time, its axes a static TransformAxes3D; world/ee_path the
                                       whole path, static
    world/ee_target                    the IK target as one point over time
    robot/joint_position               Scalars, one series per joint
    info                               static TextDocument: file, seed, objects, pushes
    planning/...                       planning episodes only: goal, keypoints and candidates (viz.rerun_plan)

Timelines: `sim_time` (duration since the episode start) carries everything at its own rate; `push` (the
boundary index k = 0..T) carries the images and segmentation, the attempts made from boundary k, and the
object poses, end effector and target at image k.

Several episodes (write_recording, spawn_viewer) share one recording: episode i of the list under root
`episode_<i>`, each on its own blueprint tab; all of them start at sim_time 0 and push 0.

Rerun is imported inside the functions, so importing this module stays cheap and works without the `viz`
extra. Rotations go in as plain xyzw arrays, the episodes' order and rerun's.
"""

from __future__ import annotations

import os
import shutil
import sys
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from kinet_manip.data.schema import ROBOT_LABEL
from kinet_manip.errors import KinetError
from kinet_manip.runfolder import atomic_path
from kinet_manip.viz.rerun_common import PUSH, RERUN_PIXEL_OFFSET, SIM_TIME, rerun_module, set_time

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

    from kinet_manip.data.reader import Episode

EXECUTED_RGBA = (40, 200, 60, 255)
REJECTED_RGBA = (220, 40, 40, 255)
EE_AXIS_LENGTH = 0.05  # m
CAMERA_PLANE_DISTANCE = 0.15  # m, how far from the camera the 3D view draws its image


def _durations(times_ns: np.ndarray) -> np.ndarray:
    return np.asarray(times_ns, dtype=np.int64).astype("timedelta64[ns]")


def _rgba8(colour: Sequence[float]) -> list[int]:
    """An rgba in [0, 1] (episode metadata) as four bytes."""
    c = np.clip(np.asarray(colour, dtype=float), 0.0, 1.0)
    if c.shape == (3,):
        c = np.append(c, 1.0)
    return np.rint(c * 255).astype(int).tolist()


def _boundary_of_attempts(executed: np.ndarray) -> np.ndarray:
    """The image boundary each push attempt starts from: the executed pushes before it."""
    executed = np.asarray(executed, dtype=np.int64)
    return np.cumsum(executed) - executed


def _send(
    rec: rr.RecordingStream, path: str, columns, *, times_ns: np.ndarray | None = None, push: np.ndarray | None = None
) -> None:
    """One send_columns call on one timeline: sim_time (control-rate samples) or push (boundary samples)."""
    rr = rerun_module()
    if (times_ns is None) == (push is None):
        raise ValueError("give exactly one of times_ns and push")
    if push is None:
        index = rr.TimeColumn(SIM_TIME, duration=_durations(times_ns))
    else:
        index = rr.TimeColumn(PUSH, sequence=np.asarray(push, dtype=np.int64))
    rec.send_columns(path, indexes=[index], columns=columns)


def _info_text(ep: Episode) -> str:
    meta = ep.metadata
    p = ep.pushes
    lines = [
        f"# {ep.path.name}",
        "",
        f"- file: `{ep.path}`",
        (
            f"- index {meta.get('index')}, seed {meta.get('seed')}, arena {meta.get('arena')}, "
            f"cameras {', '.join(ep.cameras)}"
        ),
        f"- {int(p.executed.sum())} of {len(p)} push attempts executed, {ep.duration:.2f} s simulated",
        "",
        "| object | kind | size (m) |",
        "|---|---|---|",
    ]
    for obj in meta.get("objects", []):
        size = " x ".join(f"{v:.3f}" for v in obj.get("size", []))
        lines.append(f"| {obj.get('name')} | {obj.get('kind')} | {size} |")
    rejected = [f"- attempt {i}: {r}" for i, (r, ok) in enumerate(zip(p.reasons, p.executed)) if not ok]
    if rejected:
        lines += ["", "Rejected:", *rejected]
    return "\n".join(lines)


def _log_static(ep: Episode, rec: rr.RecordingStream, root: str) -> None:
    rr = rerun_module()
    world = f"{root}/world"
    rec.log(world, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    classes = [(0, "table", [0, 0, 0, 0])]
    for i, obj in enumerate(ep.metadata.get("objects", [])):
        classes.append((i + 1, str(obj.get("name", f"object_{i}")), _rgba8(obj.get("colour", (1, 1, 1, 1)))))
    classes.append((ROBOT_LABEL, "robot", [128, 128, 128, 255]))
    rec.log(world, rr.AnnotationContext(classes), static=True)  # (id, label, rgba) per segmentation value
    rec.log(f"{root}/info", rr.TextDocument(_info_text(ep), media_type=rr.MediaType.MARKDOWN), static=True)
    if "robot_base" in ep.static_frames:
        base = ep.static_frames["robot_base"]
        rec.log(
            f"{world}/robot_base",
            rr.Transform3D(translation=base[:3], quaternion=base[3:7]),
            rr.TransformAxes3D(0.1),
            static=True,
        )
    for cam in ep.cameras:
        calib = ep.calibration[cam]
        pose = ep.static_frames[f"camera_{cam}_optical"]
        rec.log(
            f"{world}/camera/{cam}",
            rr.Transform3D(translation=pose[:3], quaternion=pose[3:7]),
            rr.Pinhole(
                image_from_camera=_rerun_pixels_k(calib["K"]),
                resolution=[int(calib["width"]), int(calib["height"])],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=CAMERA_PLANE_DISTANCE,
            ),
            static=True,
        )
    for i, obj in enumerate(ep.metadata.get("objects", [])):
        size = np.asarray(obj.get("size", (0.05, 0.05, 0.05)), dtype=float)
        rec.log(
            f"{world}/objects/object_{i}",
            rr.Boxes3D(
                half_sizes=[size / 2],
                colors=[_rgba8(obj.get("colour", (1, 1, 1, 1)))],
                labels=[str(obj.get("name", i))],
                fill_mode="solid",
            ),
            static=True,
        )


def _rerun_pixels_k(k) -> np.ndarray:
    """Our K puts pixel i's centre at i (OpenCV); rerun's image space puts it at i + 0.5."""
    k = np.array(k, dtype=float)
    k[:2, 2] += RERUN_PIXEL_OFFSET
    return k


def _log_images(ep: Episode, rec: rr.RecordingStream, root: str) -> None:
    rr = rerun_module()
    for k, t_ns in enumerate(ep.image_times):
        set_time(rec, t_ns, k)
        for cam in ep.cameras:
            base = f"{root}/world/camera/{cam}"
            if cam in ep.images:
                rec.log(f"{base}/image", rr.Image(ep.images[cam][k]))
            if cam in ep.segmentation:
                rec.log(f"{base}/segmentation", rr.SegmentationImage(ep.segmentation[cam][k]))


def _log_pushes(ep: Episode, rec: rr.RecordingStream, root: str) -> None:
    """Every attempt at its time, on every camera's image (the push camera's own pixels, the others'
    projected from the push's world line), with the earlier attempts from the same boundary, so that
    the latest value on either timeline shows all the attempts made from the current image; an empty
    batch at every boundary clears the previous push's arrows."""
    from kinet_manip.data.camera import PinholeCamera

    rr = rerun_module()
    p = ep.pushes
    boundary = _boundary_of_attempts(p.executed)
    cams = sorted(set(p.cameras) | set(ep.images))
    ends = {}  # camera -> (start, end) pixels of every attempt
    for cam in cams:
        if cam in ep.calibration:
            model = PinholeCamera.from_episode(ep, cam)
            ends[cam] = (model.project(p.start_world), model.project(p.end_world))
        own = np.array([c == cam for c in p.cameras], dtype=bool)
        if own.any():
            start, end = ends.get(cam, (np.array(p.start_px, dtype=float), np.array(p.end_px, dtype=float)))
            start, end = start.copy(), end.copy()
            start[own], end[own] = p.start_px[own], p.end_px[own]
            ends[cam] = (start, end)
    colours = [EXECUTED_RGBA if ok else REJECTED_RGBA for ok in p.executed]
    labels = ["executed" if ok else (r or "rejected") for ok, r in zip(p.executed, p.reasons)]
    for k, t_ns in enumerate(ep.image_times):
        set_time(rec, t_ns, k)
        for cam in cams:
            rec.log(f"{root}/world/camera/{cam}/image/push", rr.Arrows2D(vectors=np.zeros((0, 2))))
        rec.log(f"{root}/world/push", rr.Arrows3D(vectors=np.zeros((0, 3))))
    for j in range(len(p)):
        set_time(rec, p.times[j], boundary[j])
        same = [i for i in range(j + 1) if boundary[i] == boundary[j]]
        for cam, (start, end) in ends.items():
            rec.log(
                f"{root}/world/camera/{cam}/image/push",
                rr.Arrows2D(
                    origins=start[same] + RERUN_PIXEL_OFFSET,
                    vectors=end[same] - start[same],
                    colors=[colours[i] for i in same],
                    labels=[labels[i] for i in same],
                ),
            )
        rec.log(
            f"{root}/world/push",
            rr.Arrows3D(
                origins=p.start_world[same],
                vectors=p.end_world[same] - p.start_world[same],
                colors=[colours[i] for i in same],
                labels=[labels[i] for i in same],
                radii=0.003,
            ),
        )


def _at_boundaries(times_ns: np.ndarray, image_times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sample index, boundary k) of the latest sample at or before each image time that has one."""
    idx = np.searchsorted(times_ns, image_times, side="right") - 1
    keep = idx >= 0
    return idx[keep], np.flatnonzero(keep)


def _log_objects(ep: Episode, rec: rr.RecordingStream, root: str) -> None:
    rr = rerun_module()
    if not len(ep.object_times):
        return
    k = np.arange(len(ep.boundary_poses))
    for i in range(ep.num_objects):
        path = f"{root}/world/objects/object_{i}"
        poses = ep.object_poses[:, i]
        _send(
            rec,
            path,
            rr.Transform3D.columns(translation=poses[:, :3], quaternion=poses[:, 3:7]),
            times_ns=ep.object_times,
        )
        at = ep.boundary_poses[:, i]
        _send(rec, path, rr.Transform3D.columns(translation=at[:, :3], quaternion=at[:, 3:7]), push=k)


def _log_robot(ep: Episode, rec: rr.RecordingStream, root: str) -> None:
    rr = rerun_module()
    world = f"{root}/world"
    if len(ep.ee_times):
        rec.log(f"{world}/ee", rr.TransformAxes3D(EE_AXIS_LENGTH), static=True)
        _send(
            rec,
            f"{world}/ee",
            rr.Transform3D.columns(translation=ep.ee_pos, quaternion=ep.ee_quat),
            times_ns=ep.ee_times,
        )
        _send(rec, f"{world}/ee_target", rr.Points3D.columns(positions=ep.ee_target), times_ns=ep.ee_times)
        idx, k = _at_boundaries(ep.ee_times, ep.image_times)
        if len(idx):
            ee = rr.Transform3D.columns(translation=ep.ee_pos[idx], quaternion=ep.ee_quat[idx])
            _send(rec, f"{world}/ee", ee, push=k)
            _send(rec, f"{world}/ee_target", rr.Points3D.columns(positions=ep.ee_target[idx]), push=k)
        rec.log(f"{world}/ee_target", rr.Points3D.from_fields(colors=[(255, 160, 0, 255)], radii=0.006), static=True)
        rec.log(
            f"{world}/ee_path", rr.LineStrips3D([ep.ee_pos], colors=[(90, 140, 255, 255)], radii=0.002), static=True
        )
    if len(ep.joint_times) and ep.joint_position.size:
        n = ep.joint_position.shape[1]
        names = list(ep.joint_names) or [f"joint_{j}" for j in range(n)]
        path = f"{root}/robot/joint_position"
        rec.log(path, rr.SeriesLines(names=names), static=True)
        scalars = rr.Scalars.columns(scalars=ep.joint_position.reshape(-1)).partition([n] * len(ep.joint_times))
        _send(rec, path, scalars, times_ns=ep.joint_times)


def log_episode(ep: Episode, recording: rr.RecordingStream, entity_root: str = "episode") -> None:
    """Log one episode under `entity_root` on the `sim_time` and `push` timelines (see the module doc)."""
    root = entity_root.strip("/")
    if not root:
        raise KinetError("entity_root must name an entity, not the root '/'")
    _log_static(ep, recording, root)
    _log_images(ep, recording, root)
    _log_pushes(ep, recording, root)
    _log_objects(ep, recording, root)
    _log_robot(ep, recording, root)


def _layout(ep: Episode, root: str, name: str | None = None, model_camera: str | None = None) -> rrb.Container:
    rrb = rerun_module().blueprint
    root = root.strip("/")
    side = [rrb.Spatial2DView(origin=f"{root}/world/camera/{cam}", name=cam) for cam in ep.cameras]
    if model_camera is not None:  # the model's rendered frames beside the real one
        from kinet_manip.viz.rerun_model import model_views

        at = ep.cameras.index(model_camera)
        side[at] = rrb.Horizontal(side[at], *model_views(root, model_camera))
    if ep.planning is not None:  # a closed-loop planning episode: its goal and distance curve
        from kinet_manip.viz.rerun_plan import plan_views

        side.insert(0, rrb.Horizontal(*plan_views(root)))
    side.append(
        rrb.Tabs(
            rrb.TimeSeriesView(origin=f"{root}/robot", name="joints"),
            rrb.TextDocumentView(origin=f"{root}/info", name="info"),
        )
    )
    return rrb.Horizontal(
        rrb.Spatial3DView(origin=f"{root}/world", name="world"),
        rrb.Vertical(*side),
        column_shares=[3, 2],
        name=name or root,
    )


def blueprint(
    ep: Episode | Sequence[Episode], entity_root: str | Sequence[str] = "episode", model_camera: str | None = None
) -> rrb.Blueprint:
    """The 3D world beside one 2D view per camera (and a joints / info tab); one tab per episode for several.
    With model_camera, that camera's view gets the model's reconstructed and predicted frames beside it."""
    rrb = rerun_module().blueprint
    if isinstance(ep, Sequence):
        roots = [entity_root] * len(ep) if isinstance(entity_root, str) else list(entity_root)
        if len(roots) != len(ep):
            raise KinetError(f"{len(ep)} episodes but {len(roots)} entity roots")
        if len(ep) == 1:
            return rrb.Blueprint(_layout(ep[0], roots[0], model_camera=model_camera), collapse_panels=False)
        tabs = [_layout(e, r, f"{r}: {e.path.stem}", model_camera) for e, r in zip(ep, roots)]
        return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=False)
    if not isinstance(entity_root, str):
        raise KinetError("one episode takes one entity_root")
    return rrb.Blueprint(_layout(ep, entity_root, model_camera=model_camera), collapse_panels=False)


def _log_all(paths: Sequence[Path], rec: rr.RecordingStream, model=None) -> rrb.Blueprint:
    """Open and log each episode under `episode_<i>` (i its position in `paths`); return the blueprint.
    With a KINet `model`, also its keypoints, edges, predictions and rendered frames (viz.rerun_model)."""
    from kinet_manip.data.reader import open_episode

    if not paths:
        raise KinetError("no episode files given")
    episodes, roots = [], []
    camera = None
    for i, path in enumerate(paths):
        ep = open_episode(path)
        root = f"episode_{i}"
        log_episode(ep, rec, root)
        if ep.planning is not None:
            from kinet_manip.viz.rerun_plan import log_plan

            log_plan(ep, rec, root)
        if model is not None:
            from kinet_manip.learn.inference import predict_episode
            from kinet_manip.viz.rerun_model import log_predictions

            camera = ep.cameras[0]
            log_predictions(predict_episode(model, ep, camera), ep.image_times, rec, root)
        # Keep only what the blueprint needs: the images are the bulk of an episode.
        ep.images, ep.segmentation = {}, {}
        episodes.append(ep)
        roots.append(root)
    return blueprint(episodes, roots, model_camera=camera)


@contextmanager
def saved_recording(out: Path, application_id: str) -> Iterator[rr.RecordingStream]:
    """A recording stream saved to `out` (.rrd) through a temporary file: when the block ends cleanly the file
    is complete and renamed into place; when it raises, `out` is untouched and the temporary file removed."""
    rr = rerun_module()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    with atomic_path(out) as tmp:
        try:
            rec.save(tmp)
            yield rec
            rec.flush()  # rerun's sink error (a full disk) is raised here
        finally:
            rec.disconnect()  # closes the file sink


def write_recording(paths: list[Path], out: Path, application_id: str = "kinet_manip", model=None) -> Path:
    """Log the episodes (and, given a KINet `model`, what it predicts) into one recording (episode i under
    `episode_<i>`), with the blueprint, and save it to `out` (.rrd) through a temporary file, so that `out`
    is either complete or untouched."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise KinetError("no episode files given")
    with saved_recording(out, application_id) as rec:
        rec.send_recording_name(Path(out).stem)
        rec.send_blueprint(_log_all(paths, rec, model), make_active=True, make_default=True)
    return Path(out)


def spawn_viewer(paths: list[Path], application_id: str = "kinet_manip", model=None) -> None:
    """Log the episodes as write_recording does, streamed to a newly spawned Rerun viewer."""
    rr = rerun_module()
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise KinetError(
            "cannot open the Rerun viewer: no display (DISPLAY / WAYLAND_DISPLAY unset); "
            "use write_recording and open the .rrd elsewhere"
        )
    paths = [Path(p) for p in paths]
    if not paths:
        raise KinetError("no episode files given")
    env_path = os.environ.get("PATH")
    venv_bin = Path(sys.executable).parent
    if shutil.which("rerun") is None and (venv_bin / "rerun").exists():
        # rerun-sdk's viewer binary sits next to this interpreter, which an unactivated venv keeps off PATH.
        os.environ["PATH"] = os.pathsep.join(p for p in (str(venv_bin), env_path) if p)
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    try:
        rec.spawn()
    except RuntimeError as exc:
        first = next((line.strip() for line in str(exc).splitlines() if line.strip()), type(exc).__name__)
        raise KinetError(f"cannot spawn the Rerun viewer: {first}") from None
    finally:
        if env_path is None:
            os.environ.pop("PATH", None)
        else:
            os.environ["PATH"] = env_path
    bp = _log_all(paths, rec, model)
    rec.send_blueprint(bp, make_active=True, make_default=True)
    rec.flush()
