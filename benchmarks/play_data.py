"""What a policy can learn from a recordings folder: the three play figures of the README.

- home share: frames with the TCP within 3 cm of the home pose (every evaluation starts there);
- windows per task per hour of play (auto-annotation's, at the store's share);
- whole-task windows: language windows that start at or before the scripted task they are labelled
  with began (its `task` event in the recording), so they hold the whole skill, approach included.

Run: python benchmarks/play_data.py RECORDINGS  (after `collect`, `annotate auto`)
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from hulc2_app.annotate.store import AnnotationStore  # noqa: E402
from hulc2_app.config import FOLDERS, SimConfig  # noqa: E402
from hulc2_app.record.reader import Recording  # noqa: E402
from hulc2_app.sim.env import PlayTableEnv  # noqa: E402
from hulc2_app.tasks.catalog import TASKS  # noqa: E402
from hulc2_app.tasks.play import home_pose  # noqa: E402

HOME_RADIUS = 0.03  # m


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("recordings")
    folder = parser.parse_args().recordings
    store = AnnotationStore(FOLDERS.database_path(folder))
    home = home_pose(PlayTableEnv(SimConfig(render=False)))[0]
    near, frames, whole, lengths = 0, 0, [], []
    for recording_id, row in store.recordings().items():
        with Recording(row["path"]) as recording:
            tcp = np.array([f["robot_obs"][:3] for f in recording.iter_frames(images=False)])
            tasks = [e for e in recording.events() if e.get("kind") == "task"]
        near += int((np.linalg.norm(tcp - home, axis=1) < HOME_RADIUS).sum())
        frames += len(tcp)
        for w in store.windows(recording_id):
            lengths.append(w.length)
            # the scripted attempt of the window's task that was under way at the window's end
            under_way = [e for e in tasks if e["task"] == w.task and e["start_frame"] <= w.end_frame <= e["end_frame"]]
            whole.append(bool(under_way) and w.start_frame <= under_way[0]["start_frame"])
    coverage = store.coverage(tasks=TASKS)
    per_hour = coverage["per_task_per_hour"]
    rarest = sorted(per_hour, key=per_hour.get)[:3]
    print(f"{frames} frames ({coverage['hours']:.2f} h), {coverage['windows']} windows")
    print(f"home share: {near / frames:.1%} of frames within {HOME_RADIUS * 100:.0f} cm of the home pose")
    print(f"windows per task per hour: min {min(per_hour.values()):.1f} ({', '.join(rarest)}), "
          f"median {np.median(list(per_hour.values())):.1f}, max {max(per_hour.values()):.1f}")
    print(f"whole-task windows: {np.mean(whole):.1%}; window length median {np.median(lengths):.0f} frames "
          f"(5-95%: {np.percentile(lengths, 5):.0f}-{np.percentile(lengths, 95):.0f})")


if __name__ == "__main__":
    main()
