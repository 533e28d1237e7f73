"""The affordance model where the agent uses it: from the start states of seeded chains (`evaluate affordance
--chains N`).

Validation frames of play lie at most a couple of seconds before their interaction, so the hand is already
near the object there; at a chain's subtask the hand is wherever the previous one left it. Here each chain
is run by the scripted expert (tasks/chains.py, stopping at its first failure) and, at every subtask's start
state, the model predicts from the static image twice: with the held-out wording (or a paraphrase file's)
and with the task's first training wording, so a language miss (only the held-out wording misses) is told
apart from a vision miss (both miss). The truth is the expert's own interaction point from that state
(evaluate/failures.py); the hand's distance to it says how far the model had to look. A hit is a point within
4 cm of it, or for a release (placing, stacking) one where letting go does the task (failures.release_lands):
play lets go anywhere on the named surface, so 4 cm of the expert's one choice is stricter than the task.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from hulc2_app.affordance.predict import AffordancePredictor
from hulc2_app.evaluate.benchmark import MAX_CHAINS
from hulc2_app.evaluate.failures import AFFORDANCE_MISS, affordance_hit, expert_interaction
from hulc2_app.evaluate.paraphrases import EvaluationError, check_paraphrases
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks.catalog import CATALOG, CATEGORIES, Task
from hulc2_app.tasks.chains import default_attempt, run_chain, sample_chains
from hulc2_app.tasks.episode import RolloutResult

# the names for the catalog's categories, in the catalog's order; a new category is shown as named
FAMILY_NAMES = {"drawer": "drawer", "slider": "sliding door", "light": "lights", "lift": "lifts",
                "place": "placing", "stack": "stacking", "rotate": "rotations", "push": "pushes"}
FAMILIES: tuple[str, ...] = tuple(FAMILY_NAMES.get(c, c) for c in CATEGORIES)


def family(task: Task) -> str:
    """The task family a subtask is reported under (from the catalog category)."""
    return FAMILY_NAMES.get(task.category, task.category)


@dataclass(frozen=True)
class SubtaskMeasure:
    """One subtask's start state: where the model pointed with each wording against the expert's interaction."""

    chain: int
    position: int  # 0..4 in its chain
    task: str
    family: str
    instruction: str  # the held-out wording, or the paraphrase file's
    training_instruction: str  # the task's first training wording
    kind: str | None  # the expert's interaction: grasp, press or release (None: none from this state)
    held_out_m: float | None  # 3D distance from the predicted point to the expert's (None: nothing to compare)
    held_out_px: float | None  # the same in the 200x200 static image
    training_m: float | None
    training_px: float | None
    held_out_hit: bool | None  # the prediction serves the task (failures.affordance_hit; None: not measured)
    training_hit: bool | None
    hand_m: float | None  # the TCP's distance to the expert's interaction point at the start state
    expert_success: bool  # whether the expert then did the subtask (the chain goes on only if it did)

    @property
    def measured(self) -> bool:
        return self.kind is not None


@dataclass(frozen=True)
class AffordanceChainResult:
    """Every measured subtask of the chains, and the figures per task, per family and overall."""

    checkpoint: str
    seed: int
    chains: int
    paraphrases: tuple[str, ...]  # the tasks a paraphrase file worded (empty: the held-out wordings throughout)
    subtasks: tuple[SubtaskMeasure, ...]
    wall_s: float

    def to_dict(self) -> dict:
        done = [sum(1 for _ in _completed(self.subtasks, c)) for c in range(self.chains)]
        return {
            "checkpoint": self.checkpoint, "seed": self.seed, "chains": self.chains,
            "wordings": ("paraphrase file for " + ", ".join(self.paraphrases) + "; held-out for the rest"
                         if self.paraphrases else "held-out"),
            "miss_m": AFFORDANCE_MISS,
            "subtasks_attempted": len(self.subtasks),
            "subtasks_measured": sum(s.measured for s in self.subtasks),
            "expert_average_length": float(np.mean(done)) if done else 0.0,
            "wall_s": self.wall_s,
            "overall": summarize(self.subtasks),
            "per_family": {name: summarize(rows) for name, rows in _grouped(self.subtasks, "family", FAMILIES).items()},
            "per_task": {name: summarize(rows) for name, rows in
                         _grouped(self.subtasks, "task", tuple(t.name for t in CATALOG)).items()},
            "results": [asdict(s) for s in self.subtasks],
        }


def _completed(subtasks: Sequence[SubtaskMeasure], chain: int):
    for s in sorted((s for s in subtasks if s.chain == chain), key=lambda s: s.position):
        if not s.expert_success:
            return
        yield s


def _grouped(subtasks: Sequence[SubtaskMeasure], key: str, order: tuple[str, ...]) -> dict[str, list[SubtaskMeasure]]:
    groups: dict[str, list[SubtaskMeasure]] = {}
    for s in subtasks:
        groups.setdefault(getattr(s, key), []).append(s)
    rank = {name: i for i, name in enumerate(order)}
    return dict(sorted(groups.items(), key=lambda kv: (rank.get(kv[0], len(rank)), kv[0])))


def summarize(subtasks: Sequence[SubtaskMeasure]) -> dict:
    """Attempted and measured subtasks; median hand distance; per wording the median error, the share of
    predictions within AFFORDANCE_MISS of the expert's point and the share of hits (a release judged by where it
    lands; None where nothing was measured)."""
    measured = [s for s in subtasks if s.measured]

    def median(values: list[float]) -> float | None:
        return float(np.median(values)) if values else None

    def within(values: list[float]) -> float | None:
        return float(np.mean(np.asarray(values) <= AFFORDANCE_MISS)) if values else None

    def share(hits: list[bool | None]) -> float | None:
        known = [h for h in hits if h is not None]
        return float(np.mean(known)) if known else None

    held_out = [s.held_out_m for s in measured]
    training = [s.training_m for s in measured]
    return {"attempted": len(subtasks), "measured": len(measured), "hand_m": median([s.hand_m for s in measured]),
            "held_out_m": median(held_out), "held_out_4cm_share": within(held_out),
            "held_out_hit_share": share([s.held_out_hit for s in measured]),
            "training_m": median(training), "training_4cm_share": within(training),
            "training_hit_share": share([s.training_hit for s in measured])}


def _at_start(predictor: AffordancePredictor, env: PlayTableEnv, calibration, task: Task, instruction: str) -> dict:
    """The expert's interaction from the current state, the predictions' distances to it with both wordings
    and the hand's; None throughout where the expert makes no interaction from here (the state is kept)."""
    yardstick = expert_interaction(env, task)
    if yardstick is None:
        return dict.fromkeys(("kind", "held_out_m", "held_out_px", "held_out_hit", "training_m", "training_px",
                              "training_hit", "hand_m"))
    rgb = env.observe()["rgb_static"]

    def miss(text: str) -> tuple[float, float, bool | None]:
        prediction = predictor.predict(rgb, text, calibration)
        return (float(np.linalg.norm(prediction.world - yardstick.point)),
                float(np.linalg.norm(prediction.pixel - yardstick.pixel)),
                affordance_hit(env, task, yardstick, prediction.world))

    (held_m, held_px, held_hit), (training_m, training_px, training_hit) = miss(instruction), miss(task.train[0])
    return {"kind": yardstick.kind, "held_out_m": held_m, "held_out_px": held_px, "held_out_hit": held_hit,
            "training_m": training_m, "training_px": training_px, "training_hit": training_hit,
            "hand_m": float(np.linalg.norm(env.tcp_pose()[0] - yardstick.point))}


def check_chain_count(chains: object) -> None:
    """EvaluationError unless chains is a whole number from 1 to MAX_CHAINS (the benchmark's bound)."""
    if isinstance(chains, bool) or not isinstance(chains, int) or not 1 <= chains <= MAX_CHAINS:
        raise EvaluationError(f"the number of chains must be a whole number from 1 to {MAX_CHAINS}, not {chains!r}")


def measure_chains(predictor: AffordancePredictor, env: PlayTableEnv, chains: int, seed: int,
                   paraphrases: Mapping[str, Sequence[str]] | None = None,
                   progress: Callable[[int], None] | None = None) -> AffordanceChainResult:
    """Run `chains` seeded chains (sample_chains(chains, seed)) with the scripted expert in `env` (which must
    render) and measure the predictor at each subtask's start state. A task the paraphrase file names is worded
    by one of its instructions, drawn from (seed, chain index); the others by their held-out wording.
    progress(chain index) after each chain."""
    check_chain_count(chains)
    if not env.config.render:
        raise EvaluationError("the chain-state evaluation needs an environment that renders the static camera")
    wordings = check_paraphrases(paraphrases) if paraphrases else {}
    import torch

    torch.set_num_threads(1)  # as the benchmark: the figures must not depend on the machine's thread count
    calibration = env.camera_calibrations()["static"]
    expert = default_attempt(env)  # the scripted expert with its catalog wording, tasks/chains.py's budget
    started = time.perf_counter()
    rows: list[SubtaskMeasure] = []
    for index, chain in enumerate(sample_chains(chains, seed)):
        rng = np.random.default_rng([seed, index])
        measured: list[SubtaskMeasure] = []  # this chain's, in order

        def attempt(task: Task, index: int = index, rng: np.random.Generator = rng,
                    measured: list[SubtaskMeasure] = measured) -> RolloutResult:
            texts = wordings.get(task.name)
            instruction = texts[int(rng.integers(len(texts)))] if texts else task.eval[0]
            figures = _at_start(predictor, env, calibration, task, instruction)
            with env.without_images():  # the expert reads the scene, not the cameras
                run = expert(task)
            measured.append(SubtaskMeasure(index, len(measured), task.name, family(task), instruction, task.train[0],
                                           **figures, expert_success=bool(run.success)))
            return run

        run_chain(env, chain, attempt=attempt)  # resets to the chain's layout, stops at the expert's first failure
        rows += measured
        if progress is not None:
            progress(index)
    return AffordanceChainResult(str(predictor.folder), seed, chains, tuple(sorted(wordings)), tuple(rows),
                                 time.perf_counter() - started)
