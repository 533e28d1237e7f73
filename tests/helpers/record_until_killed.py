"""Records scripted play forever, printing the number of frames written after each one (crash test)."""

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

from hulc2_app.record.session import EnvRecording  # noqa: E402
from hulc2_app.sim.env import PlayTableEnv  # noqa: E402
from hulc2_app.tasks.play import scripted_play  # noqa: E402

env = PlayTableEnv()
session = EnvRecording(env, sys.argv[1], source="scripted", seed=0, name="crash")


def on_step(action, obs, info):
    session.step(action, obs, info)
    print(session.recorder.frames, flush=True)


scripted_play(env, 10**9, 0, on_step=on_step, on_reset=session.start)
