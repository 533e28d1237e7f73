"""The language check: does a wording lie nearest to its own task's training wordings?

The policy and the affordance model see an instruction only as its sentence embedding, and learn each task
from the embeddings of its training wordings. A wording nearer (by cosine, the best over a task's training
wordings) to another task's training wordings than to its own is one the models are likely to read as that
other task. This measures it for the catalog's held-out wordings, or any paraphrase file's, with the encoder
the models use.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from hulc2_app.evaluate.paraphrases import EvaluationError
from hulc2_app.language import DEFAULT_MODEL, SentenceEncoder, shared_encoder
from hulc2_app.tasks.catalog import CATALOG, Task, wording_key


def held_out_wordings(tasks: Sequence[Task] = CATALOG) -> dict[str, list[str]]:
    """Each task's held-out evaluation wordings (what `eval` gives its subtasks)."""
    return {task.name: list(task.eval) for task in tasks}


@dataclass(frozen=True)
class TaskResult:
    """How many of one task's wordings lie nearest to its own training wordings."""

    task: str
    wordings: int
    correct: int
    in_training: int = 0  # of the wordings, those that are one of its own training wordings (lower case, spaces)

    @property
    def accuracy(self) -> float:
        return self.correct / self.wordings if self.wordings else 0.0

    def to_dict(self) -> dict:
        return {"wordings": self.wordings, "correct": self.correct, "accuracy": self.accuracy,
                "in_training": self.in_training}


@dataclass(frozen=True)
class Confusion:
    """A wording nearer to another task's training wordings than to its own task's."""

    task: str  # the task it was written for
    wording: str
    guessed: str  # the task whose training wordings it lies nearest to
    nearest: str  # that task's nearest training wording
    cosine: float  # their cosine
    right_nearest: str  # the nearest of its own task's training wordings
    right_cosine: float  # and their cosine

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class LanguageCheck:
    """Per task and overall: the share of wordings nearest to their own task; the confusions listed."""

    encoder: str
    source: str  # "held-out" or the paraphrase file
    per_task: tuple[TaskResult, ...]
    confusions: tuple[Confusion, ...]

    @property
    def wordings(self) -> int:
        return sum(t.wordings for t in self.per_task)

    @property
    def correct(self) -> int:
        return sum(t.correct for t in self.per_task)

    @property
    def accuracy(self) -> float:
        return self.correct / self.wordings if self.wordings else 0.0

    @property
    def in_training(self) -> int:
        return sum(t.in_training for t in self.per_task)

    def to_dict(self) -> dict:
        return {"encoder": self.encoder, "source": self.source, "wordings": self.wordings, "correct": self.correct,
                "accuracy": self.accuracy, "in_training": self.in_training,
                "per_task": {t.task: t.to_dict() for t in self.per_task},
                "confusions": [c.to_dict() for c in self.confusions]}


def check_language(wordings: Mapping[str, Sequence[str]], encoder: SentenceEncoder | None = None,
                   source: str = "held-out", tasks: Sequence[Task] = CATALOG) -> LanguageCheck:
    """For each task's wordings (task name -> instructions, e.g. read_paraphrases' result) the task whose
    training wordings each lies nearest to (the best cosine over that task's training wordings; a tie goes to
    the task listed first). A wording that is one of its task's training wordings is counted (in_training): it
    is not new to the models."""
    names = [t.name for t in tasks]
    unknown = [name for name in wordings if name not in names]
    if unknown:
        raise EvaluationError(f"unknown task names {', '.join(map(repr, unknown[:5]))}; the task catalog lists the "
                              "known names")
    encoder = encoder or shared_encoder(DEFAULT_MODEL)
    train = [(i, text) for i, t in enumerate(tasks) for text in t.train]
    owner = np.array([i for i, _ in train])
    train_vectors = encoder.encode([text for _, text in train])
    per_task, confusions = [], []
    for name, texts in wordings.items():
        right = names.index(name)
        similarity = encoder.encode(list(texts)) @ train_vectors.T if texts else np.zeros((0, len(train)))
        correct = 0
        for text, row in zip(texts, similarity, strict=True):
            best = np.full(len(tasks), -np.inf)
            np.maximum.at(best, owner, row)
            guess = int(np.argmax(best))
            if guess == right:
                correct += 1
                continue
            nearest = int(np.argmax(np.where(owner == guess, row, -np.inf)))
            own = int(np.argmax(np.where(owner == right, row, -np.inf)))
            confusions.append(Confusion(name, text, names[guess], train[nearest][1], float(row[nearest]),
                                        train[own][1], float(row[own])))
        own_keys = {wording_key(t) for t in tasks[right].train}
        per_task.append(TaskResult(name, len(texts), correct, sum(wording_key(t) in own_keys for t in texts)))
    return LanguageCheck(encoder.name, source, tuple(per_task), tuple(confusions))
