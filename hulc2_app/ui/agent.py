"""AgentController: the Agent tab's server side. An instruction, or a seeded 5-task chain, handed to an agent
that acts in the live sim instead of teleop; what it predicts and does step by step; the oracle's verdict.

The agent is one of agent/hulc2.py's kinds, built with the active affordance model and policy (the Train
tab's choice). Loading them takes seconds, so it happens in a background thread and what was loaded is kept
per kind and checkpoint. The run itself lives in the sim thread: SimLoop.run_agent steps it one action per
tick, and a sim listener counts its steps, feeds the optional recording and ends each subtask (a chain's
next one starts after a success). The oracle judges a catalog task, so a free-text instruction is judged by
one: its own task for a catalog wording, else the task of the nearest catalog wording, always shown and
overridable. An abstract instruction is planned instead (ui/plan_run.py): its subtasks, which the user may
edit, run in closed loop, the next one decided after each verdict outside the sim thread.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.agent.kinds import AGENT_KINDS, AgentFactory, agent_factory
from hulc2_app.agent.recording import AgentRecording
from hulc2_app.errors import Hulc2Error
from hulc2_app.language import clean_instruction
from hulc2_app.planning.closed_loop import LoopConfig, observe
from hulc2_app.planning.plan import Plan
from hulc2_app.policy.config import MAX_STEPS
from hulc2_app.record.recorder import RecordingError
from hulc2_app.sim.env import PlayTableEnv, StepInfo
from hulc2_app.sim.observation import Observation
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.chains import instruction_for, sample_chains
from hulc2_app.tasks.episode import Agent, RolloutResult
from hulc2_app.training.run_folder import WEIGHTS, Run
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.judge import Judgement, TaskJudge
from hulc2_app.ui.models import ModelsController
from hulc2_app.ui.plan_run import Planned, PlanRun
from hulc2_app.ui.teleop import TeleopController
from hulc2_app.wording import plural

DEFAULT_KIND = "hulc2"
KEEP_LOADED = 3  # agents kept loaded (each holds its models in memory): switching kinds back is instant
PENDING, RUNNING = "pending", "running"


# ---------------------------------------------------------------- a run
class _Watched:
    """The agent as the sim loop runs it, telling the controller when it has been reset (its prediction made),
    before its first step."""

    def __init__(self, agent: Agent, on_reset: Callable[[Observation], None]) -> None:
        self.agent, self.on_reset = agent, on_reset

    def reset(self, instruction: str, obs: Observation, task=None) -> None:
        self.agent.reset(instruction, obs, task)
        self.on_reset(obs)

    def act(self, obs: Observation) -> np.ndarray:
        return self.agent.act(obs)

    @property
    def phase(self) -> str:
        return self.agent.phase

    def info(self) -> dict:
        return self.agent.info()


@dataclass
class Subtask:
    """One instruction of a run (a chain has five) and how it is going; written in the sim thread."""

    task: str
    instruction: str
    judged: Judgement
    agent: Agent
    acting: _Watched | None = None
    started: bool = False  # the agent was reset (its prediction is known)
    steps: int = 0  # budgeted steps so far
    approach_steps: int = 0
    result: RolloutResult | None = None
    ended: bool = False
    recorded: bool = False  # the recording has its instruction event


@dataclass
class _Run:
    kind: str
    budget: int
    subtasks: list[Subtask]
    record: bool
    seed: int | None  # the chain's
    index: int = 0  # the subtask acting
    over: bool = False
    stop_asked: bool = False  # ended by stop(), not by the gizmo or a reset
    recording: AgentRecording | None = None
    saved: Path | None = None
    failure: str | None = None  # why the recording stopped
    plan: PlanRun | None = None  # a plan's closed loop: it decides each next subtask

    @property
    def current(self) -> Subtask:
        return self.subtasks[self.index]


def verdict(result: RolloutResult, budget: int) -> str:
    """A subtask's outcome in words."""
    approach = f" (+ {plural(result.approach_steps, 'approach step')})" if result.approach_steps else ""
    if result.success:
        return f"success: the oracle saw {result.task} after {plural(result.steps, 'step')}{approach}"
    return {"budget": f"failed: {result.task} not done within the budget of {budget} steps{approach}",
            "gave_up": f"gave up: {result.error}", "error": f"error: {result.error}",
            "stopped": "stopped: teleop has the arm again"}[result.reason or "error"]


def _row(sub: Subtask, acting: bool) -> dict:
    result = sub.result
    state = RUNNING if acting else PENDING
    if result is not None:
        state = "success" if result.success else result.reason
    return {"task": sub.task, "instruction": sub.instruction, "result": state, "steps": sub.steps,
            "approach_steps": sub.approach_steps}


class AgentController:
    """The agent the Agent tab runs in the live sim: its kind and checkpoints, one run at a time, its status."""

    def __init__(self, teleop: TeleopController, models: ModelsController, recordings_dir: str | Path,
                 on_saved: Callable[[Path], None] = lambda path: None, max_steps: int | None = None) -> None:
        self.teleop = teleop
        self.loop = teleop.loop
        self.models = models
        self.recordings_dir = Path(recordings_dir)
        self.max_steps = max_steps  # steps per subtask; None: CALVIN's (the benchmark's)
        self.kind = DEFAULT_KIND
        self.judge = TaskJudge()
        # called in the sim thread when a run is over, with whether the user took the arm back by other means
        # than stop() (the gizmo, a reset): then the gizmo is where the user has it
        self.run_listeners: list[Callable[[bool], None]] = []
        self.loading: str | None = None  # what is being loaded, while it is
        self._on_saved = on_saved
        self._factories: dict[tuple, AgentFactory] = {}
        self._failed: dict[tuple, str] = {}  # why an agent did not load, by the same key
        self._load_lock = threading.Lock()
        self._run: _Run | None = None
        self._ticket: object | None = None  # the latest run asked for (a stop while it loads cancels it)
        self.planned: Planned | None = None  # the latest plan made (the tab's plan box shows its calls)
        self.loop.add_listener(self._on_step)

    def close(self) -> None:
        """Stop a running agent (its recording is finalised)."""
        if self.running:
            self.stop()

    # ---------------------------------------------------------------- the agent
    def set_kind(self, kind: str) -> None:
        """Choose the agent (agent/kinds.py AGENT_KINDS) and load it in the background."""
        if kind not in AGENT_KINDS:
            raise UserError(f"no agent {kind!r}; choose one of {', '.join(AGENT_KINDS)}")
        self.kind = kind
        self.prepare()

    def prepare(self) -> None:
        """Load the chosen kind's agent in the background; one that failed to load with the same checkpoints is
        not tried again here (a run tries again and says why)."""
        kind = self.kind

        def load() -> None:
            try:
                self._factory(kind, retry=False)
            except Hulc2Error:
                pass  # status() shows why

        threading.Thread(target=load, name="agent-load", daemon=True).start()

    def checkpoints(self, kind: str | None = None) -> dict[str, Run | None]:
        """The active run of each model kind the agent kind acts with (None: there is none)."""
        return {what: self.models.active_run(what) for what in AGENT_KINDS[kind or self.kind].checkpoints}

    def _key(self, kind: str) -> tuple[tuple, dict[str, Run]]:
        """What a loaded agent is kept by (the kind, its checkpoints and their weights' times) and the runs."""
        runs = self.checkpoints(kind)
        for what, run in runs.items():
            if run is None:
                raise UserError(f"the {kind} agent needs an active {what} model: train one or choose one in the "
                                "Train tab")
        try:
            return (kind, *((str(run.path), (run.path / WEIGHTS).stat().st_mtime_ns) for run in runs.values())), runs
        except OSError:
            raise UserError("an active model was removed or cannot be read; choose another in the Train tab") from None

    def load_error(self) -> str | None:
        """Why the chosen kind's agent did not load with its active checkpoints, if it did not."""
        try:
            return self._failed.get(self._key(self.kind)[0])
        except UserError:
            return None  # a missing model: the models line says so

    def _factory(self, kind: str, retry: bool = True) -> AgentFactory:
        key, runs = self._key(kind)
        with self._load_lock:
            if key in self._factories:
                return self._factories[key]
            if not retry and key in self._failed:
                raise UserError(self._failed[key])
            names = ", ".join(run.name for run in runs.values())
            self.loading = f"loading the {kind} agent ({names}) ..." if names else None
            try:
                make = agent_factory(kind, **{what: run.path for what, run in runs.items()})
            except (Hulc2Error, OSError) as exc:
                self._failed[key] = f"the {kind} agent could not be loaded ({names}): {exc}"
                raise UserError(self._failed[key]) from None
            finally:
                self.loading = None
            self._failed.pop(key, None)
            self._factories[key] = make
            while len(self._factories) > KEEP_LOADED:
                self._factories.pop(next(iter(self._factories)))
            return make

    # ---------------------------------------------------------------- runs
    @property
    def running(self) -> bool:
        run = self._run
        return run is not None and not run.over

    def run(self, instruction: str, judge_task: str | None = None, record: bool = False) -> Judgement:
        """Let the chosen agent act on an instruction from the current scene, judged by `judge_task` or the
        judged catalog task; returns the judgement. Waits while the agent loads (seconds, the first time)."""
        try:
            text = clean_instruction(instruction)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        judged = self.judge.judge(text, judge_task)
        self._start([(judged.task, text, judged)], record)
        return judged

    def run_chain(self, seed: int, record: bool = False) -> list[str]:
        """A seeded 5-task chain from its own scene, each subtask in its held-out wording, until one fails;
        returns the chain's tasks."""
        if self.teleop.recording:
            raise UserError("stop the teleop recording first: a chain starts from its own scene, and a recording is "
                            "one reset-free stream")
        chain = sample_chains(1, int(seed))[0]
        subtasks = [(name, instruction_for(get_task(name), held_out=True), Judgement(name, "chain"))
                    for name in chain.tasks]
        self._start(subtasks, record, chain.scene, int(seed))
        return chain.tasks

    def stop(self) -> bool:
        """Hand the arm back to teleop now (also cancels a run still loading); False if nothing was acting."""
        self._ticket = None
        run = self._run
        if run is None or run.over:
            return False
        run.stop_asked = True
        self.loop.stop_agent().result(timeout=10)
        if run.plan is not None:  # between two subtasks no agent acts: the run ends here
            self.loop.call(lambda env: None if run.over or not run.current.ended else self._end_run(run))
        return True

    # ---------------------------------------------------------------- plans
    def plan(self, instruction: str, backend: str = "offline") -> Plan:
        """Plan an abstract instruction on the scene as it is now (the planner runs in the caller's thread: a
        language model may take seconds); PlanError with the planner's message."""
        try:
            text = clean_instruction(instruction)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        self.planned = Planned.make(text, backend, self.loop.call(observe))
        return self.planned.plan

    def check_plan(self, text: str) -> Plan:
        """The plan box's calls grounded in the scene now, as they would run; PlanError quoting the line."""
        return self._planned().checked(text, self.loop.call(observe))

    def run_plan(self, text: str, record: bool = False, config: LoopConfig | None = None) -> Plan:
        """Carry out the plan box's calls (the latest plan, maybe edited) in closed loop with the chosen agent,
        within the loop's bounds; returns the plan it starts with. Nothing runs when a line is refused (PlanError
        quoting it)."""
        planned = self._planned()
        state = self.loop.call(observe)
        execution = planned.execution(text, state, config)
        step = execution.next(state)
        if step is None:
            raise UserError(execution.result.stopped or "nothing to do: what the plan asks holds already")
        self._start([(step.task, step.instruction, Judgement(step.task, "plan"))], record,
                    plan=PlanRun(planned, execution))
        return execution.plan

    def _planned(self) -> Planned:
        if self.planned is None:
            raise UserError("press Plan it first: the plan is made from the instruction on the scene as it is")
        return self.planned

    def _start(self, subtasks: list[tuple[str, str, Judgement]], record: bool, scene=None, seed: int | None = None,
               plan: PlanRun | None = None) -> None:
        ticket = self._ticket = object()
        kind = self.kind
        make = self._factory(kind)  # seconds the first time; a Stop meanwhile cancels the run
        if self._ticket is not ticket:
            return
        if plan is not None:
            plan.make = make
        env = self.loop.env
        base = seed or 0
        # made here, not in the sim thread: building a policy agent reads its checkpoint (and nothing of MjData)
        run = _Run(kind, self.max_steps or MAX_STEPS,
                   [Subtask(task, text, judged, make(env, base + i)) for i, (task, text, judged) in enumerate(subtasks)],
                   record, seed, plan=plan)

        def begin(env: PlayTableEnv) -> None:
            if scene is not None:
                self.teleop.reset_here(env, scene=scene)  # an agent still acting stops here
            self._run = run
            self._begin_subtask(run)

        self.loop.call(begin)

    # sim thread from here on
    def _begin_subtask(self, run: _Run) -> None:
        sub = run.current
        sub.acting = _Watched(sub.agent, lambda obs: self._started(run, sub, obs))
        begun = self.loop.run_agent(sub.acting, get_task(sub.task), sub.instruction, run.budget,
                                    on_done=lambda result: self._done(run, sub, result))
        begun.add_done_callback(lambda future: self._not_begun(run, sub, future.exception()))

    def _not_begun(self, run: _Run, sub: Subtask, exc: BaseException | None) -> None:
        """The agent's reset raised what no agent should (a bug): the subtask fails with it, the run ends."""
        if exc is not None and sub.result is None:
            logging.getLogger(__name__).error("the agent could not start: %r", exc)
            sub.result = RolloutResult(sub.task, sub.instruction, False, 0, "error", f"{type(exc).__name__}: {exc}")
            self._end_subtask(run, sub)

    def _started(self, run: _Run, sub: Subtask, obs: Observation) -> None:
        """The agent was reset on obs (its prediction made); the recording, if asked for, begins the subtask."""
        sub.started = True

        def begin() -> None:
            if run.recording is None:  # the run's first subtask: one file for the whole run
                run.recording = AgentRecording(self.loop.env, self.recordings_dir, seed=run.seed)
            run.recording.begin(sub.agent, sub.instruction, get_task(sub.task), obs)
            sub.recorded = True

        if run.record and run.failure is None:
            self._recording(run, begin)

    def _recording(self, run: _Run, write: Callable[[], object]) -> None:
        """Write to the run's recording; a disk that fails stops it (what is on disk is recovered at the next
        start) and the status says so."""
        try:
            write()
        except (OSError, RecordingError) as exc:
            name = run.recording.path.name if run.recording is not None else "the recording"
            run.recording, run.failure = None, f"the recording stopped: {exc}; {name} is recovered at the next start"

    def _done(self, run: _Run, sub: Subtask, result: RolloutResult) -> None:
        """on_done: the episode is over. A step that ended it (success, budget) reaches the listener after this,
        which records it and then ends the subtask; otherwise (stopped, gave up) it ends now."""
        sub.result = result
        if result.steps + result.approach_steps == sub.steps + sub.approach_steps:
            self._end_subtask(run, sub)

    def _on_step(self, env: PlayTableEnv, obs: Observation, info: StepInfo) -> None:
        run = self._run
        if run is None or run.over:
            return
        sub = run.current
        if sub.ended:
            return
        episode = getattr(self.loop.source, "episode", None)
        if episode is not None and episode.agent is sub.acting:
            counts = episode.steps, episode.approach_steps
        elif sub.result is not None:
            counts = sub.result.steps, sub.result.approach_steps
        else:  # not begun yet: this was a teleop step
            return
        if sum(counts) > sub.steps + sub.approach_steps:  # the agent took this step
            sub.steps, sub.approach_steps = counts
            if run.recording is not None:
                self._recording(run, lambda: run.recording.step(None, obs, info))
        if sub.result is not None:
            self._end_subtask(run, sub)

    def _end_subtask(self, run: _Run, sub: Subtask) -> None:
        sub.ended = True
        if run.recording is not None and sub.recorded:
            self._recording(run, lambda: run.recording.end(sub.result))
        if run.plan is not None and not run.stop_asked and sub.result.reason != "stopped":
            state = observe(self.loop.env)  # the verdict's state, read before teleop steps again
            threading.Thread(target=self._plan_next, args=(run, sub, state), name="agent-plan", daemon=True).start()
        elif sub.result.success and run.index + 1 < len(run.subtasks) and not run.stop_asked:
            run.index += 1
            self._begin_subtask(run)
        else:
            self._end_run(run)

    def _plan_next(self, run: _Run, sub: Subtask, state) -> None:
        """A plan's loop decides on the verdict (retry, go on, replan) outside the sim thread; the next subtask
        begins in it, unless the run was stopped meanwhile."""
        after = run.plan.after(sub.result, state, self.loop.env, len(run.subtasks))
        following = None if after is None else Subtask(after[0].task, after[0].instruction,
                                                       Judgement(after[0].task, "plan"), after[1])

        def begin(env: PlayTableEnv) -> None:
            if run.over:
                return
            if following is None or run.stop_asked or self._run is not run:  # over, stopped, or another run began
                self._end_run(run)
                return
            run.subtasks.append(following)
            run.index = len(run.subtasks) - 1
            self._begin_subtask(run)

        self.loop.post(begin)

    def _end_run(self, run: _Run) -> None:
        run.over = True
        if run.plan is not None:
            run.plan.ended(run.current.result, run.stop_asked)
        if run.recording is not None:
            recording, run.recording = run.recording, None
            try:
                run.saved = recording.close()
            except (OSError, RecordingError) as exc:
                run.failure = (f"the recording could not be finalised ({exc}); its frames up to the last second are "
                               f"in {recording.path.name}, which is recovered at the next start")
        if run.saved is not None:  # registering reads the file: not in the sim thread
            threading.Thread(target=self._register, args=(run,), daemon=True).start()
        taken_over = run.current.result is not None and run.current.result.reason == "stopped" and not run.stop_asked
        for listener in list(self.run_listeners):
            listener(taken_over)

    def _register(self, run: _Run) -> None:
        try:
            self._on_saved(run.saved)
        except (Hulc2Error, OSError) as exc:
            logging.getLogger(__name__).exception("registering %s failed", run.saved)
            run.failure = f"{run.saved.name} was saved but could not be registered for annotation: {exc}"

    # ---------------------------------------------------------------- what the tab shows
    def prediction(self):
        """(Prediction, Target) of the subtask acting or last acted, for the heatmap and the marker; None when
        its agent predicts nothing (hulc, expert) or has not yet."""
        run = self._run
        approach = getattr(run.current.agent, "approach", None) if run is not None else None
        if approach is None or approach.prediction is None or approach.target is None:
            return None
        return approach.prediction, approach.target

    def status(self) -> dict:
        """What the tab shows, JSON-friendly: the kind and its models, loading, the run's phase, steps against
        the budget, the prediction, the verdict the moment the oracle gives it, and a chain's rows."""
        models = {what: (run.name if run is not None else None) for what, run in self.checkpoints().items()}
        status = {"kind": self.kind, "run_kind": None, "models": models, "loading": self.loading, "load_error": self.load_error(),
                  "running": self.running, "instruction": None, "judged": None, "phase": None, "steps": 0,
                  "budget": self.max_steps or MAX_STEPS, "approach_steps": 0, "prediction": None,
                  "verdict": None, "chain": [], "seed": None, "completed": 0, "plan": None,
                  "recording": {"saved": None, "failure": None, "frames": None}}
        run = self._run
        if run is None:
            return status
        sub = run.current
        acting = sub.result is None and not run.over
        prediction = self.prediction()
        status.update(
            run_kind=run.kind, budget=run.budget, instruction=sub.instruction, judged=sub.judged.to_dict(),
            phase=sub.agent.phase if sub.started else ("starting" if acting else None), steps=sub.steps,
            approach_steps=sub.approach_steps,
            prediction={**prediction[1].to_dict(), "warning": prediction[0].flat_warning()} if prediction else None,
            verdict=({"success": sub.result.success, "reason": sub.result.reason, "error": sub.result.error,
                      "text": verdict(sub.result, run.budget)} if sub.result is not None else None),
            seed=run.seed, completed=next((i for i, s in enumerate(run.subtasks) if not (s.result and s.result.success)),
                                          len(run.subtasks)),
            chain=[_row(s, i == run.index and acting) for i, s in enumerate(run.subtasks)] if run.seed is not None else [],
            plan=run.plan.status(run.subtasks, acting, run.over) if run.plan is not None else None,
            recording={"saved": str(run.saved) if run.saved else None, "failure": run.failure,
                       "frames": run.recording.frames if run.recording is not None else None})
        return status

