"""Paraphrase files: the instructions an evaluation gives each task, for wordings the catalog never had.

A JSON object mapping catalog task names to lists of instructions, the same for `evaluate policy` and
`eval`; every way it can be wrong gets a message naming the task and the instruction.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

from hulc2_app.errors import Hulc2Error
from hulc2_app.language import clean_instruction
from hulc2_app.tasks.catalog import TASKS

MAX_PARAPHRASE_BYTES = 1_000_000
MAX_PARAPHRASES = 100  # per task


class EvaluationError(Hulc2Error, ValueError):
    """An evaluation that cannot run as asked (a bad setting or paraphrase file); the message says why."""


def read_paraphrases(path: str | Path) -> dict[str, list[str]]:
    """A paraphrase file: a JSON object mapping catalog task names to lists of instructions; EvaluationError
    names what is wrong with any other file."""
    path = Path(path)
    if not path.is_file():
        raise EvaluationError(f"no paraphrase file at {path}")
    size = path.stat().st_size
    if size > MAX_PARAPHRASE_BYTES:
        raise EvaluationError(f"{path} has {size} bytes; a paraphrase file may have at most {MAX_PARAPHRASE_BYTES}")
    try:
        value = json.loads(path.read_bytes().decode("utf-8"), object_pairs_hook=_no_duplicates)
    except UnicodeDecodeError:
        raise EvaluationError(f"{path} is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise EvaluationError(f"{path} is not valid JSON ({exc})") from None
    except EvaluationError as exc:
        raise EvaluationError(f"{path}: {exc}") from None
    try:
        return check_paraphrases(value)
    except EvaluationError as exc:
        raise EvaluationError(f"{path}: {exc}") from None


def _no_duplicates(pairs: list[tuple[str, object]]) -> dict:
    keys = [k for k, _ in pairs]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise EvaluationError(f"{', '.join(map(repr, twice))} appear more than once; name each task once")
    return dict(pairs)


def check_paraphrases(value: object) -> dict[str, list[str]]:
    """The mapping task name -> instructions, checked (catalog names, 1..MAX_PARAPHRASES instructions each,
    every one a usable instruction) and with its whitespace normalised."""
    if not isinstance(value, Mapping):
        raise EvaluationError(f"paraphrases are a JSON object of task names to lists of instructions, not a "
                              f"{type(value).__name__}")
    if not value:
        raise EvaluationError("the paraphrases name no task")
    unknown = [name for name in value if name not in TASKS]
    if unknown:
        raise EvaluationError(f"unknown task names {', '.join(map(repr, unknown[:5]))}"
                              f"{' and more' if len(unknown) > 5 else ''}; the task catalog lists the known names")
    out = {}
    for name, texts in value.items():
        if not isinstance(texts, (list, tuple)) or not texts:
            raise EvaluationError(f"{name}: give a non-empty list of instructions, not {_describe(texts)}")
        if len(texts) > MAX_PARAPHRASES:
            raise EvaluationError(f"{name} has {len(texts)} instructions; at most {MAX_PARAPHRASES} per task")
        cleaned = []
        for i, text in enumerate(texts):
            if not isinstance(text, str):
                raise EvaluationError(f"{name}, instruction {i + 1}: an instruction is a string, not {_describe(text)}")
            try:
                cleaned.append(clean_instruction(text))
            except ValueError as exc:
                raise EvaluationError(f"{name}, instruction {i + 1}: {exc}") from None
        out[name] = cleaned
    return out


def _describe(value: object) -> str:
    return "an empty list" if value in ([], ()) else f"a {type(value).__name__}"
