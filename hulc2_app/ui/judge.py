"""Which catalog task the oracle judges a typed instruction by: a catalog wording's own task, else the task of
the nearest wording by meaning (sentence embeddings) and shared words (which tell left from right)."""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass

import numpy as np

from hulc2_app.tasks.catalog import CATALOG, get_task
from hulc2_app.ui.errors import UserError

MEANING_WEIGHT = 0.7  # the nearest wording: sentence similarity, the rest shared words (which tell left from right)


def _normalised(text: str) -> str:
    return " ".join(text.lower().split()).rstrip(".!")


def _words(text: str) -> set[str]:
    return set(re.findall(r"[a-z]+", text.lower()))


def catalog_wordings() -> dict[str, str]:
    """Every catalog wording (training and held-out paraphrases), normalised, and its task's name."""
    return {_normalised(text): task.name for task in CATALOG for text in (*task.train, *task.eval)}


@dataclass(frozen=True)
class Judgement:
    """The catalog task the oracle judges an instruction by, and why that one."""

    task: str
    # "catalog" (one of its wordings), "nearest" (the closest wording), "chosen" (by the user), "chain", "plan"
    how: str
    wording: str | None = None  # the nearest catalog wording
    score: float | None = None  # its similarity, 0..1

    def describe(self) -> str:
        if self.how == "nearest":
            return f"{self.task} (nearest catalog wording: “{self.wording}”, similarity {self.score:.2f})"
        return self.task + {"catalog": " (a catalog wording)", "chosen": " (as chosen)", "chain": "",
                            "plan": " (a plan's subtask)"}[self.how]

    def to_dict(self) -> dict:
        return {"task": self.task, "how": self.how, "wording": self.wording, "score": self.score,
                "text": self.describe()}


class TaskJudge:
    """Instruction -> catalog task: an exact catalog wording is its task; anything else the task of the wording
    most like it (sentence embeddings, which know synonyms, and shared words, which the embeddings blur:
    "left" and "right" embed alike). The sentence encoder loads on the first free-text instruction."""

    def __init__(self) -> None:
        self.wordings = catalog_wordings()
        self._keys = list(self.wordings)
        self._key_words = [_words(k) for k in self._keys]
        self._encoder = None
        self._vectors: np.ndarray | None = None
        self._lock = threading.Lock()

    def judge(self, text: str, task: str | None = None) -> Judgement:
        """The task for a cleaned instruction; `task` (a catalog name) overrides the judging."""
        if task is not None:
            try:
                return Judgement(get_task(task).name, "chosen")
            except KeyError:
                raise UserError(f"no catalog task {task!r} to judge by; choose one from the list") from None
        key = _normalised(text)
        if key in self.wordings:
            return Judgement(self.wordings[key], "catalog", key, 1.0)
        meaning = self._vectors_for() @ self._encoder.encode([key])[0]
        words = _words(key)
        shared = np.array([len(words & w) / max(len(words | w), 1) for w in self._key_words])
        score = MEANING_WEIGHT * meaning + (1 - MEANING_WEIGHT) * shared
        best = int(np.argmax(score))
        return Judgement(self.wordings[self._keys[best]], "nearest", self._keys[best], float(score[best]))

    def _vectors_for(self) -> np.ndarray:
        from hulc2_app.language import LanguageModelError, shared_encoder

        with self._lock:
            if self._vectors is None:
                try:
                    self._encoder = shared_encoder()
                except LanguageModelError as exc:
                    raise UserError(f"{exc}; or choose the task to judge by") from None
                self._vectors = self._encoder.encode(self._keys)
            return self._vectors
