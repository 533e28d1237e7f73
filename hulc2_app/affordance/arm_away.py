"""Labelled frames shown again with the arm moved away: the recorded scene, the hand somewhere else.

Play labels a frame only shortly before its interaction (annotate/labels.py), so in nearly every training image the
hand is already at the named object, and a model can learn "where the hand is" instead of "where the named object
is"; from a chain's start state, the hand elsewhere, it then misses by tens of centimetres (README, Affordances). A
simulator can show the same scene with the hand elsewhere: the recorded state is restored, the arm put at home or at
a reachable pose away from the labelled point (a block in the hand carried along), and the static camera rendered and
JPEG-coded as the recorder does. Nothing the label is about moves, so the label still holds.

The renders are made once per labelled frame and settings, and kept beside the dataset cache.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.record.cache import recording_key, resize_image
from hulc2_app.record.reader import Recording, decode_jpeg
from hulc2_app.record.recorder import RecordConfig, encode_jpeg
from hulc2_app.sim.controller import HOME_ARM_Q
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.rotations import mat_to_quat, top_down
from hulc2_app.tasks.symbolic import snapshot

VERSION = 1  # of the renders: a change of how they are made makes new ones
POSE_POOL = 48  # reachable arm poses, drawn once: an IK solve costs more than a render
MIN_DISTANCE_M = 0.2  # the hand at least this far from the labelled point (a handover is ~5-10 cm from it)
# where the random poses put the TCP: above the table in front of the robot, the hand pointing down
_TCP_LOW, _TCP_HIGH = np.array([0.25, -0.35, 0.15]), np.array([0.70, 0.35, 0.45])
_REACHED_M = 0.01


@dataclass(frozen=True)
class ArmPoses:
    """Arm joint vectors and where each puts the TCP."""

    q: np.ndarray  # (P, 7)
    tcp: np.ndarray  # (P, 3) m, world

    def away_from(self, point: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A pose whose TCP is at least MIN_DISTANCE_M from the point (the farthest one if none is)."""
        distance = np.linalg.norm(self.tcp - point, axis=1)
        far = np.flatnonzero(distance >= MIN_DISTANCE_M)
        return self.q[rng.choice(far) if len(far) else int(np.argmax(distance))]


def reachable_poses(env: PlayTableEnv, rng: np.random.Generator, count: int = POSE_POOL) -> ArmPoses:
    """Home and up to count - 1 poses with the TCP at a random point above the table, hand down at a random heading,
    that the IK reaches (targets it cannot reach are drawn again, a bounded number of times)."""
    qs, tcps = [HOME_ARM_Q], [env.controller.tcp_pose(HOME_ARM_Q)[0]]
    for _ in range(20 * count):
        if len(qs) == count:
            break
        target = rng.uniform(_TCP_LOW, _TCP_HIGH)
        q = env.controller.solve(target, mat_to_quat(top_down(rng.uniform(-np.pi / 2, np.pi / 2))))
        tcp = env.controller.tcp_pose(q)[0]
        if np.linalg.norm(tcp - target) < _REACHED_M:
            qs.append(q)
            tcps.append(tcp)
    return ArmPoses(np.array(qs), np.array(tcps))


def render_arm_away(env: PlayTableEnv, state: np.ndarray, arm_q: np.ndarray) -> np.ndarray:
    """The static camera's image of a recorded state with the arm at arm_q (a held block carried along)."""
    env.set_state(state)
    env.pose_arm(arm_q, carry=snapshot(env).held())
    return env.observe()["rgb_static"]


@dataclass(frozen=True)
class ArmAwayImages:
    """One re-rendered image per labelled training frame (frames shared by windows rendered once)."""

    images: np.ndarray  # (U, S, S, 3) uint8, a memmap
    row: np.ndarray  # (len(samples),): each sample's image


def _key(recordings: Mapping[str, str | Path], frames: np.ndarray, size: int, seed: int) -> str:
    files = {rid: recording_key(path) for rid, path in sorted(recordings.items())}
    digest = hashlib.sha1(json.dumps({"files": files, "size": size, "seed": seed, "version": VERSION}).encode())
    digest.update(np.ascontiguousarray(frames).tobytes())
    return digest.hexdigest()[:16]


def build_arm_away(recording_ids: list[str], recordings: Mapping[str, str | Path], recording: np.ndarray,
                   frame: np.ndarray, world: np.ndarray, size: int, cache_root: str | Path, seed: int = 0,
                   on_progress: Callable[[int, int], None] | None = None) -> ArmAwayImages:
    """The arm-away image of every sample (recording index, frame, labelled world point), at the model's image size;
    read from the cache when these samples were rendered before, else rendered (about 10 ms a frame here) and kept."""
    pairs = np.stack([recording, frame], axis=1).astype(np.int64)
    unique, row = np.unique(pairs, axis=0, return_inverse=True)
    used = {recording_ids[r]: recordings[recording_ids[r]] for r in np.unique(recording)}
    folder = Path(cache_root) / "arm-away"
    path = folder / f"{_key(used, unique, size, seed)}.npy"
    if path.exists():
        images = np.load(path, mmap_mode="r")
        if images.shape == (len(unique), size, size, 3):
            return ArmAwayImages(images, row.reshape(-1))
    folder.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(f".{os.getpid()}.part")
    out = np.lib.format.open_memmap(partial, mode="w+", dtype=np.uint8, shape=(len(unique), size, size, 3))
    first_of = {tuple(p): i for i, p in reversed(list(enumerate(pairs)))}  # a sample of each frame: its point
    rng = np.random.default_rng(seed)
    env = PlayTableEnv()
    quality = RecordConfig().jpeg_quality
    try:
        poses = reachable_poses(env, rng)
        done = 0
        for r in np.unique(unique[:, 0]):
            wanted = {int(f): i for i, (rr, f) in enumerate(unique) if rr == r}
            with Recording(recordings[recording_ids[r]]) as rec:
                for item in rec.iter_frames(min(wanted), max(wanted) + 1, images=False):
                    i = wanted.get(item["frame"])
                    if i is None:
                        continue
                    point = world[first_of[(int(r), item["frame"])]]
                    rgb = render_arm_away(env, item["state"], poses.away_from(point, rng))
                    out[i] = resize_image(decode_jpeg(encode_jpeg(rgb, quality)), size)  # as recorded frames are
                    done += 1
                    if on_progress is not None:
                        on_progress(done, len(unique))
        out.flush()
        del out
        os.replace(partial, path)
    finally:
        env.close()
        partial.unlink(missing_ok=True)
    return ArmAwayImages(np.load(path, mmap_mode="r"), row.reshape(-1))
