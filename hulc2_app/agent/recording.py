"""An agent's rollouts as an ordinary recording (source "agent"): the frames as any recording holds them, and
what the agent thought as events, so a run opens in the Recordings tab and in Foxglove like play data.

Events, at the frame they happened: "instruction" (a subtask begins: its text and the task it is judged
by), "affordance" (the agent's prediction: pixel, depth, sigma, world point and target), "phase" (the
agent's phase changed: approach, policy, ...) and "task" (the subtask ended: start and end frame,
success, and why it failed), the same kind scripted play writes, so the timeline marks it. A subtask's span
ends at the frame of the state its last action led to (the next subtask's first frame, or the file's last), so
the oracle reading the recording judges it as the live verdict did.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hulc2_app.record.session import EnvRecording
from hulc2_app.sim.env import PlayTableEnv, StepInfo
from hulc2_app.sim.observation import Observation
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.episode import Agent, RolloutResult

SOURCE = "agent"


class AgentRecording:
    """Records one or more subtasks of an agent in one file: begin(...) per subtask, step(...) per env step
    (a rollout's on_step), end(result) when it is over, close() once."""

    def __init__(self, env: PlayTableEnv, directory: str | Path, name: str | None = None,
                 seed: int | None = None) -> None:
        self._session = EnvRecording(env, directory, source=SOURCE, seed=seed, name=name)
        self._agent: Agent | None = None
        self._phase: str | None = None
        self._predicted = False
        self._start = 0

    @property
    def path(self) -> Path:
        return self._session.recorder.path

    @property
    def frames(self) -> int:
        return self._session.recorder.frames

    def begin(self, agent: Agent, instruction: str, task: Task | None, obs: Observation) -> None:
        """A subtask starts from obs (after the agent's reset, so its first prediction is known)."""
        self._session.start(obs)
        self._agent, self._phase, self._predicted = agent, None, False
        self._start = self.frames
        self._session.recorder.event("instruction", text=instruction, task=task.name if task else None)
        self._note_agent()

    def step(self, action: np.ndarray | None, obs: Observation, info: StepInfo) -> None:
        """The frame the action was taken from; what the agent says about itself when it changed."""
        self._note_agent()
        self._session.step(action, obs, info)

    def end(self, result: RolloutResult) -> None:
        """The subtask is over: a task event over its frames up to the state it ended in (written next: the next
        subtask's first frame, or by close()), with the verdict and its reason."""
        self._session.recorder.event("task", task=result.task, start_frame=self._start,
                                     end_frame=self.frames, success=result.success,
                                     reason=result.reason, steps=result.steps, approach_steps=result.approach_steps)
        self._agent = None

    def close(self) -> Path:
        """Write the state the last subtask ended in and finalise the file (renamed into place, as every
        recording); its path."""
        self._session.finish()
        return self._session.close()

    def _note_agent(self) -> None:
        if self._agent is None:
            return
        info = self._agent.info()
        prediction = info.get("prediction")
        if prediction and not self._predicted:
            self._session.recorder.event("affordance", **prediction)
            self._predicted = True
        phase = self._agent.phase
        if phase != self._phase:
            self._session.recorder.event("phase", phase=phase)
            self._phase = phase
