"""Affordance labels from play data (HULC++): where the gripper closed on something, seen beforehand.

Walking a recording in order: when the gripper command goes from open to closed and the finger pads
touch something within the next few frames (a grasp), or when a closed gripper first touches
something ("mask on close": pressing a button, pushing a block or a handle), the TCP's world point at
that moment labels the frames before it (at most `horizon`, never before the gripper last opened):
its static-camera pixel and depth, and its pixel in each frame's gripper camera. Beyond the paper, a
closed hand that opens on a block it holds (a release: placing, stacking) labels the frames since its
grasp, so placing instructions get a target too. Only frames inside language-annotated windows are
kept, each with its window's instruction, and a window's frames only by the interaction it is about
(window_interaction), not by the end of the task before it.

Each label also says how the hand came to it: the gripper command it held on the way (open for a grasp,
closed for a press or while carrying a block), its heading there and where it was APPROACH_FRAMES before
(relative to the point), which the HULC++ agent's approach copies (affordance/approach_style.py).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hulc2_app.annotate.auto import UNREADABLE, Progress, no_progress, scan, unreadable_reason
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import DATA, FOLDERS, SimConfig
from hulc2_app.record.reader import Recording
from hulc2_app.record.recorder import RecordingError
from hulc2_app.sim.cameras import CameraCalibration
from hulc2_app.sim.contacts import fingers_in_contact
from hulc2_app.sim.env import ROBOT_OBS_NAMES, PlayTableEnv
from hulc2_app.sim.observation import Frame
from hulc2_app.sim.rotations import euler_to_mat, yaw_of
from hulc2_app.tasks.catalog import TASKS
from hulc2_app.training.run_folder import write_atomically

DEFAULT_HORIZON = DATA.label_horizon
CONTACT_WAIT = 8  # frames the fingers may take to reach the object after the close command
# frames before an interaction at which the hand's place is kept: a third of a second at 15 Hz, where play's
# hand is about to make its last move in (5-6 cm above a block or a button, 2-7 cm beside a handle or a block)
APPROACH_FRAMES = 5
RELEASE_CATEGORIES = ("place", "stack")  # catalog categories whose instruction is about the release
HOLDING_WIDTH = 0.01  # m between the fingers: a closed hand this open holds something (a block: 3.6 cm)
_GRIPPER_WIDTH = ROBOT_OBS_NAMES.index("gripper_width")


@dataclass(frozen=True)
class Interaction:
    """A moment the gripper closed on (or pressed) something, and where."""

    frame: int
    point: np.ndarray  # TCP world position then
    kind: str  # "grasp", "press" or "release"
    since: int  # first frame that may be labelled by it (after the last opening; for a release, its grasp)
    yaw: float  # the hand's heading then (rad)
    approach: np.ndarray  # the TCP APPROACH_FRAMES before (not before `since`), minus point

    @property
    def grip(self) -> float:
        """The gripper command held on the way here: open before a grasp, closed to press or to carry."""
        return 1.0 if self.kind == "grasp" else -1.0

    def first_labelled(self, horizon: int) -> int:
        """The first frame it labels: `horizon` frames back, or for a release the whole carry since its grasp.
        A placing or stacking subtask starts where the block was lifted, the hand far from where it goes;
        the last seconds of a carry alone would show the block only beside its place."""
        return self.since if self.kind == "release" else max(self.since, self.frame - horizon)


@dataclass
class LabelSet:
    """Labelled frames, one row per (frame, window) pair."""

    recording_id: list[str] = field(default_factory=list)
    frame: list[int] = field(default_factory=list)
    window_id: list[int] = field(default_factory=list)
    text: list[str] = field(default_factory=list)
    task: list[str] = field(default_factory=list)
    static_uv: list[np.ndarray] = field(default_factory=list)
    static_depth: list[float] = field(default_factory=list)
    gripper_uv: list[np.ndarray] = field(default_factory=list)  # NaN where the point is out of view
    world: list[np.ndarray] = field(default_factory=list)
    interaction_frame: list[int] = field(default_factory=list)
    grip: list[float] = field(default_factory=list)  # the interaction's Interaction.grip
    yaw: list[float] = field(default_factory=list)  # the hand's heading at the interaction
    approach: list[np.ndarray] = field(default_factory=list)  # the interaction's Interaction.approach
    # "path: why" for recordings that could not be read, and the store's rows that are not a recording's or a window's
    skipped: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.frame)

    def extend(self, other: LabelSet) -> None:
        """Append another set's rows (and its skipped files)."""
        for name in self.__dataclass_fields__:
            getattr(self, name).extend(getattr(other, name))

    def save(self, path: str | Path) -> Path:
        """Write the set as one .npz, whole or not at all (the Train tab reads it while it may be rewritten)."""
        path = Path(path)
        write_atomically(path, lambda f: np.savez_compressed(
            f,
            recording_id=np.array(self.recording_id), frame=np.array(self.frame, dtype=np.int64),
            window_id=np.array(self.window_id, dtype=np.int64), text=np.array(self.text), task=np.array(self.task),
            static_uv=np.array(self.static_uv, dtype=np.float32).reshape(-1, 2),
            static_depth=np.array(self.static_depth, dtype=np.float32),
            gripper_uv=np.array(self.gripper_uv, dtype=np.float32).reshape(-1, 2),
            world=np.array(self.world, dtype=np.float32).reshape(-1, 3),
            interaction_frame=np.array(self.interaction_frame, dtype=np.int64),
            grip=np.array(self.grip, dtype=np.float32), yaw=np.array(self.yaw, dtype=np.float32),
            approach=np.array(self.approach, dtype=np.float32).reshape(-1, 3),
        ))
        return path

    def stats(self) -> dict:
        per_task: dict[str, dict] = {}
        for task, window in zip(self.task, self.window_id, strict=True):
            entry = per_task.setdefault(task or "(none)", {"frames": 0, "windows": set()})
            entry["frames"] += 1
            entry["windows"].add(window)
        return {
            "labelled_frames": len(self),
            "windows": len(set(self.window_id)),
            "skipped": list(self.skipped),
            "per_task": {k: {"frames": v["frames"], "windows": len(v["windows"])} for k, v in sorted(per_task.items())},
        }


def static_calibration(recording: Recording) -> CameraCalibration:
    """The static camera as it was recorded; RecordingError naming the file if its metadata lacks a usable one."""
    try:
        cam = recording.cameras["static"]
        return CameraCalibration(cam["name"], int(cam["width"]), int(cam["height"]), float(cam["fovy_deg"]),
                                 np.array(cam["cam_to_world"], dtype=float).reshape(4, 4))
    except (KeyError, TypeError, ValueError) as exc:  # metadata is only text from a file
        raise RecordingError(f"{recording.path.name} has no usable static camera calibration in its metadata "
                             f"({type(exc).__name__}: {exc}); labels are projected with it") from None


def find_interactions(frames: list[Frame], env: PlayTableEnv) -> Iterator[Interaction]:
    """Grasps, presses and releases in a recording's frames (no images needed), in order."""
    last_open = 0
    grasped: int | None = None  # the frame of the grasp the hand still holds
    touching = True  # a closed hand that holds nothing: whether it touched something at the frame before
    free_since = 0  # the frame it last let go of what it touched
    previous = float(frames[0]["rel"][6]) if frames else 1.0  # frames that start closed start no grasp
    if previous <= 0 and _holds(frames[0], env):
        grasped = 0  # a block held from before the first frame: its release is still one
    for k, frame in enumerate(frames):
        gripper = float(frame["rel"][6])
        if gripper > 0:
            if previous <= 0:
                last_open = k
                if grasped is not None and _holds(frame, env):  # closed -> open on a held block: a release
                    yield _interaction(frames, k, "release", grasped)
            grasped = None
        elif previous > 0:  # open -> closed: a grasp if the fingers meet something while closing
            if _touches_while_closing(frames, k, env):
                grasped = k
                yield _interaction(frames, k, "grasp", last_open)
            else:
                touching = False
        elif grasped is None:
            # a closed hand stays closed from one press or push to the next: each new touch is one ("mask
            # on close"), the touch that goes on is the same one
            env.set_state(frame["state"])
            now = fingers_in_contact(env)
            if now and not touching:
                yield _interaction(frames, k, "press", max(last_open, free_since))
            elif touching and not now:
                free_since = k
            touching = now
        previous = gripper


def _interaction(frames: list[Frame], k: int, kind: str, since: int) -> Interaction:
    robot = frames[k]["robot_obs"]
    point = robot[:3].copy()
    before = frames[max(since, k - APPROACH_FRAMES)]["robot_obs"][:3]
    return Interaction(k, point, kind, since, yaw_of(euler_to_mat(robot[3:6])), before - point)


def _holds(frame: Frame, env: PlayTableEnv) -> bool:
    """Whether the hand holds something: fingers apart on it (closed on nothing they meet), and touching it."""
    if frame["robot_obs"][_GRIPPER_WIDTH] < HOLDING_WIDTH:
        return False
    env.set_state(frame["state"])
    return fingers_in_contact(env)


def _touches_while_closing(frames: list[Frame], k: int, env: PlayTableEnv) -> bool:
    for j in range(k, min(k + CONTACT_WAIT, len(frames))):
        if frames[j]["rel"][6] > 0:
            return False
        env.set_state(frames[j]["state"])
        if fingers_in_contact(env):
            return True
    return False


def names_a_release(task: str | None) -> bool:
    """Whether a catalog task's instruction names where a held block is let go (placing, stacking)."""
    return task in TASKS and TASKS[task].category in RELEASE_CATEGORIES


def window_interaction(interactions: list[Interaction], start: int, end: int,
                       horizon: int = DEFAULT_HORIZON, task: str | None = None) -> Interaction | None:
    """The interaction a window's instruction is about, which alone labels the window's frames: the last one
    inside the window, or the grasp of a release inside it that was grasped inside it too (a rotation), but
    the release itself where the window's task names where a held block goes (placing, stacking: a pick and
    place in one window is about the place). A window that starts before its task may hold the end of the
    task before (a block released, a button pressed); labelling its first frames with that would teach the
    model, and the approach style, the wrong place for the instruction. A window with none inside takes the
    next one whose frames reach it."""
    inside = [i for i in interactions if start < i.frame <= end]
    if not inside:
        return next((i for i in interactions if i.frame > end and i.first_labelled(horizon) <= end), None)
    last = inside[-1]
    if last.kind == "release" and not names_a_release(task):
        grasp = next((i for i in inside if i.kind == "grasp" and i.frame == last.since), None)
        if grasp is not None:
            return grasp
    return last


def extract_recording(recording: Recording, store: AnnotationStore, env: PlayTableEnv,
                      horizon: int = DEFAULT_HORIZON, out: LabelSet | None = None,
                      frames: list[Frame] | None = None) -> LabelSet:
    """Labels of one recording's annotated frames (frames: its image-less frames, if already read)."""
    out = out if out is not None else LabelSet()
    windows = store.windows(recording.recording_id)
    if not windows:
        return out
    static = static_calibration(recording)  # before reading the frames: a file without one is refused at once
    if frames is None:
        frames = list(recording.iter_frames(images=False))
    interactions = list(find_interactions(frames, env))
    own = {w.id: window_interaction(interactions, w.start_frame, w.end_frame, horizon, w.task) for w in windows}
    for interaction in interactions:
        first = interaction.first_labelled(horizon)
        u, v, depth = static.project(interaction.point)
        for f in range(first, interaction.frame):
            covering = [w for w in windows if w.start_frame <= f <= w.end_frame and own[w.id] is interaction]
            if not covering:
                continue
            env.set_state(frames[f]["state"])
            cal = env.camera_calibrations()["gripper"]
            gu, gv, gdepth = cal.project(interaction.point)
            visible = gdepth > 0 and 0 <= gu < cal.width and 0 <= gv < cal.height
            for w in covering:
                out.recording_id.append(recording.recording_id)
                out.frame.append(f)
                out.window_id.append(w.id)
                out.text.append(w.text)
                out.task.append(w.task or "")
                out.static_uv.append(np.array([u, v]))
                out.static_depth.append(float(depth))
                out.gripper_uv.append(np.array([gu, gv]) if visible else np.array([np.nan, np.nan]))
                out.world.append(interaction.point)
                out.interaction_frame.append(interaction.frame)
                out.grip.append(interaction.grip)
                out.yaw.append(interaction.yaw)
                out.approach.append(interaction.approach)
    return out


def extract_all(directory: str | Path, store: AnnotationStore, horizon: int = DEFAULT_HORIZON,
                on_progress: Progress = no_progress) -> LabelSet:
    """Labels of every annotated recording in the store; one that cannot be read is skipped (in `skipped`, with
    why, as are the store's unreadable rows) and the others are labelled. on_progress(share of recordings done,
    what) as it goes."""

    env = PlayTableEnv(SimConfig(render=False))
    labels = LabelSet(skipped=store.unreadable())  # recordings() leaves out a path out of the folder: never opened
    annotated = [info for rid, info in store.recordings().items() if Path(info["path"]).exists() and store.windows(rid)]
    for number, info in enumerate(annotated):
        on_progress(number / len(annotated), f"recording {number + 1} of {len(annotated)}")
        part = LabelSet()  # a file that fails half-way adds nothing
        try:
            with Recording(info["path"]) as recording:
                extract_recording(recording, store, env, horizon, part)
        except UNREADABLE as exc:  # damage or bad metadata inside the file: the rest are labelled
            labels.skipped.append(f"{info['path']}: {unreadable_reason(exc)}")
            continue
        labels.extend(part)
    on_progress(1.0, f"{len(labels)} labelled frames")
    return labels


def extract_labels(directory: str | Path, store: AnnotationStore, horizon: int = DEFAULT_HORIZON,
                   out: str | Path | None = None, on_progress: Progress = no_progress) -> dict:
    """`labels extract`: register the folder's recordings, label their annotated frames and save the set (by
    default as the folder's labels file); its stats with where it went. Damaged files are skipped with why."""
    skipped = scan(directory, store)[1]
    labels = extract_all(directory, store, horizon, on_progress)
    labels.skipped[:0] = skipped
    out = Path(out or FOLDERS.labels_path(directory))
    labels.save(out)
    return {"saved": str(out), **labels.stats()}
