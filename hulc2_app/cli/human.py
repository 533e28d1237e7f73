"""A command's result as people read it (without --json): lines, aligned tables and rounded figures.

Any result renders generically: a figure gets three significant digits and the unit its key names
(`wall_seconds` -> "2.6 s", `rate` -> "95%", `bytes` -> "1.9 MB"), a nested dict becomes indented key lines, a
list of dicts or a dict of dicts (per task) an aligned table. A command whose result a generic view does not
read well (the catalog's wordings, chains as task sequences, what play failed at) has its own formatter in
FORMATTERS. `--json` prints the result itself; nothing here changes it.
"""

from __future__ import annotations

import json
import numbers
from collections.abc import Callable, Mapping
from typing import Any

from hulc2_app.wording import duration, figure, percent, plural, plus_minus

Unit = Callable[[float], str]
_SHARES = {"rate", "rates", "accuracy", "share"}  # key words of a share of one, shown as a percentage
WIDE = 100  # a list of names longer than this goes one per line


def _metres(value: float) -> str:
    return f"{figure(100 * value)} cm" if abs(value) < 1 else f"{figure(value)} m"


def _megabytes(value: float) -> str:
    return f"{figure(value)} MB"


_UNITS: dict[str, Unit] = {  # by the key's last word
    "s": duration, "seconds": duration,
    "minutes": lambda v: f"{figure(v)} min", "m": _metres, "px": lambda v: f"{figure(v)} px",
    "hz": lambda v: f"{figure(v)} Hz", "bytes": lambda v: _megabytes(v / 1e6), "megabytes": _megabytes,
}


def unit_of(key: str) -> Unit | None:
    """How a figure under this key is shown, from the words of the key (None: a plain number)."""
    words = str(key).lower().split("_")
    if words[-1] in _UNITS:
        return _UNITS[words[-1]]
    if words[-2:] == ["pixel", "error"]:
        return _UNITS["px"]
    if _SHARES & set(words):
        return percent
    return None


def scalar(value: Any, unit: Unit | None = None) -> str:
    """One value as text: a number rounded (in its unit), yes/no, "-" for nothing."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if _is_number(value):
        if unit is not None:
            return unit(value)
        return str(value) if isinstance(value, numbers.Integral) else figure(value)
    return str(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)  # numpy's numbers too


def _is_scalar(value: Any) -> bool:
    return value is None or isinstance(value, (str, bool)) or _is_number(value)


def _cell(value: Any, unit: Unit | None) -> str:
    """A table cell: a scalar, a list joined, a dict of counts as "name n"."""
    if _is_scalar(value):
        return scalar(value, unit)
    if isinstance(value, Mapping):
        return ", ".join(f"{k} {_cell(v, unit_of(k) or unit)}" for k, v in value.items())
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(v, (list, tuple)) for v in value):
            return ", ".join("(" + ", ".join(_cell(v, unit) for v in item) + ")" for item in value)
        return ", ".join(_cell(v, unit) for v in value)
    return json.dumps(value, default=str)


def table(rows: list[Mapping], indent: int = 0, units: Mapping[str, Unit | None] | None = None) -> list[str]:
    """Rows of the same kind as aligned columns under their keys; numbers right-aligned."""
    columns = list(dict.fromkeys(k for row in rows for k in row))
    units = dict(units or {})
    cells = [[_cell(row.get(c), units.get(c, unit_of(c))) if c in row else "" for c in columns] for row in rows]
    numeric = [all(_is_number(row.get(c)) for row in rows if row.get(c) is not None) for c in columns]
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(columns)]

    def line(values: list[str]) -> str:
        text = "  ".join(v.rjust(w) if num else v.ljust(w) for v, w, num in zip(values, widths, numeric, strict=True))
        return "  " * indent + text.rstrip()

    return [line(columns), *(line(r) for r in cells)]


def _rows_by_name(value: Mapping) -> bool:
    """A dict of dicts of cell values (per task, per worker): a table, one row per key."""
    return bool(value) and all(isinstance(v, Mapping) and v and all(
        _is_scalar(x) or (isinstance(x, (list, tuple, Mapping)) and all(map(_is_scalar, _values(x))))
        for x in v.values()) for v in value.values())


def _values(value: Any) -> list:
    return list(value.values()) if isinstance(value, Mapping) else list(value)


def lines(result: Mapping, indent: int = 0, inherited: Unit | None = None) -> list[str]:
    """A dict as key lines (values aligned), its nested dicts indented and its records as tables."""
    pad = "  " * indent
    width = max((len(str(k)) for k in result), default=0) + 1
    out: list[str] = []
    for key, value in result.items():
        unit = unit_of(key) or inherited
        label = f"{key}:"
        if _is_scalar(value):
            out.append(f"{pad}{label.ljust(width)} {scalar(value, unit)}")
        elif not value:
            out.append(f"{pad}{label.ljust(width)} none")
        elif isinstance(value, Mapping):
            if _rows_by_name(value):
                header = str(key).removeprefix("per_").removesuffix("s")
                out += [f"{pad}{label}", *table([{header: name, **row} for name, row in value.items()], indent + 1)]
            else:
                out += [f"{pad}{label}", *lines(value, indent + 1, unit)]
        elif all(isinstance(v, Mapping) for v in value):
            out += [f"{pad}{label}", *table(list(value), indent + 1)]
        elif all(_is_scalar(v) for v in value):
            joined = ", ".join(scalar(v, unit) for v in value)
            if len(joined) <= WIDE:
                out.append(f"{pad}{label.ljust(width)} {joined}")
            else:
                out += [f"{pad}{label}", *(f"{pad}  {scalar(v, unit)}" for v in value)]
        else:
            out += [f"{pad}{label}", *(f"{pad}  {_cell(v, unit)}" for v in value)]
    return out


# ---------------------------------------------------------------- per-command views
def _tasks(result: dict) -> list[str]:
    """Each task with how many training wordings it has and its canonical one (the first)."""
    rows = [{"task": t["name"], "category": t["category"], "wordings": len(t["train"]), "instruction": t["train"][0]}
            for t in result["tasks"]]
    wordings = sum(len(t["train"]) for t in result["tasks"])
    return [*table(rows), "", f"{plural(result['count'], 'task')}, {plural(wordings, 'training wording')}; --json "
                                f"lists every wording (training and held-out)"]


def _language_check(result: dict) -> list[str]:
    """The overall share, the tasks with a miss, each confusion on a line (--json has every task)."""
    source = "the held-out wordings" if result["source"] == "held-out" else result["source"]
    seen = f", {result['in_training']} of them training wordings" if result["in_training"] else ""
    out = [f"{result['correct']} of {plural(result['wordings'], 'wording')} ({percent(result['accuracy'])}) lie nearest "
           f"to their own task's training wordings ({source}{seen}; encoder {result['encoder']})"]
    missed = [{"task": task, **row} for task, row in result["per_task"].items() if row["correct"] < row["wordings"]]
    tasks = len(result["per_task"])
    out.append(f"tasks all right: {tasks - len(missed)} of {tasks}")
    if missed:
        out += ["tasks with a miss:", *table(missed, 1)]
    out.append("confusions:" if result["confusions"] else "confusions: none")
    for c in result["confusions"]:
        out.append(f"  {c['task']}: “{c['wording']}” -> {c['guessed']} (“{c['nearest']}” {c['cosine']:.3f}; its own "
                   f"best “{c['right_nearest']}” {c['right_cosine']:.3f})")
    return out


def _chains(result: dict) -> list[str]:
    done = result.get("completed")
    rows = [{"chain": i, **({"done": done[i - 1]} if done else {}), "tasks": " -> ".join(tasks)}
            for i, tasks in enumerate(result["chains"], 1)]
    out = [f"{plural(result['count'], 'chain')} (seed {result['seed']})", *table(rows)]
    if done:
        rates = "  ".join(f"{n}: {percent(r)}" for n, r in result["success_rate"].items())
        out += ["", f"success at 1-5 in a row: {rates}", f"average length: {figure(result['average_length'])}"]
    return out


def _play(result: dict) -> list[str]:
    rendering = "with cameras" if result.get("rendering", True) else "physics only"
    out = [f"{plural(result['steps'], 'step')} ({duration(result['simulated_seconds'])} simulated) in "
           f"{duration(result['wall_seconds'])}: {figure(result['steps_per_second'])} steps/s, {rendering}",
           f"tasks: {result['tasks_attempted']} attempted, {result['tasks_succeeded']} succeeded"]
    for event in result.get("failed", []):
        why = f": {event['why']}" if event.get("why") else ""
        out.append(f"  failed: {event['task']} (steps {event['start_step']}-{event['end_step']}){why}")
    out.append(f"blocks lost: {', '.join(result['blocks_lost']) or 'none'}")
    if result.get("events"):
        out += ["events:", *table(result["events"], 1)]
    return out


def _collect(result: dict) -> list[str]:
    """The figures, then the tasks: the failed ones named with their counts, a table per task, the workers."""
    shown = {k: v for k, v in result.items()
             if k not in ("tasks_attempted", "tasks_succeeded", "per_task", "workers")}
    per_task = result.get("per_task", {})
    failed = sorted(((row["failed"], task) for task, row in per_task.items() if row["failed"]), reverse=True)
    cut = sum(row["cut_short"] for row in per_task.values())
    out = [*lines(shown), f"tasks: {result['tasks_attempted']} attempted, {result['tasks_succeeded']} succeeded"
           + (f", {cut} cut short by the end of play" if cut else "")]
    out.append("failed: " + (", ".join(f"{task} {n} of {per_task[task]['attempted']}" for n, task in failed)
                             if failed else "none"))
    if per_task:
        out += ["per_task:", *table([{"task": task, **row} for task, row in per_task.items()], 1)]
    workers = [{k: v for k, v in w.items() if k != "per_task"} for w in result.get("workers", [])]
    return out + (["workers:", *table(workers, 1)] if workers else [])


def _recover(result: dict) -> list[str]:
    recovered, alone = len(result["recovered"]), len(result["left_alone"])
    return [f"recovered {plural(recovered, 'file')}, left {plural(alone, 'file')} alone (one line each above)"
            if recovered or alone else "nothing to recover"]


def _prune(result: dict) -> list[str]:
    removed, alone = len(result["removed"]), len(result["left_alone"])
    if not removed and not alone:
        return ["no stale caches"]
    verb = "would remove" if result["dry_run"] else "removed"
    return [f"{verb} {plural(removed, 'cache folder')} ({_megabytes(result['freed_bytes'] / 1e6)}), left "
            f"{plural(alone, 'folder')} alone (one line each above)"]


def _stats(result: dict) -> list[str]:
    """Windows per task and per hour in one table (the two dicts side by side)."""
    per_hour = result.get("per_task_per_hour", {})
    rest = {k: v for k, v in result.items() if k not in ("per_task", "per_task_per_hour")}
    rows = [{"task": task, "windows": n, "per_hour": per_hour.get(task)} for task, n in result["per_task"].items()]
    return [*lines(rest), "per_task:", *table(rows, 1)]


def _predict(result: dict) -> list[str]:
    """The depth with its uncertainty in one figure."""
    shown = {k: v for k, v in result.items() if k != "sigma"}
    shown["depth"] = plus_minus(100 * result["depth"], 100 * result["sigma"], "cm")
    return lines(shown)


def _evaluate_policy(result: dict) -> list[str]:
    """The figures and the per-task table; of the trials only the failed ones (--json has them all)."""
    failed = [{k: t.get(k) for k in ("task", "trial", "instruction", "steps", "reason", "error")}
              for t in result["trials"] if not t["success"]]
    out = lines({k: v for k, v in result.items() if k != "trials"})
    return out + (["failed trials:", *table(failed, 1)] if failed else ["failed trials: none"])


def _evaluate_affordance(result: dict) -> list[str]:
    """On recordings: the generic view. With --chains: the figures, then a table per family (and all) and per
    task, the held-out wording's columns beside the training wording's; --json has every subtask."""
    if "per_family" not in result:
        return lines(result)
    figures = {k: v for k, v in result.items() if k not in ("overall", "per_family", "per_task", "results")}
    columns = {"attempted": "attempted", "measured": "n", "hand_m": "hand", "held_out_m": "held-out",
               "held_out_4cm_share": "held-out 4cm", "held_out_hit_share": "held-out hit", "training_m": "training",
               "training_4cm_share": "training 4cm", "training_hit_share": "training hit"}
    units = {"hand": _metres, "held-out": _metres, "training": _metres, "held-out 4cm": percent,
             "training 4cm": percent, "held-out hit": percent, "training hit": percent}

    def rows(groups: Mapping, name: str) -> list[dict]:
        return [{name: group, **{columns[k]: v for k, v in row.items() if k in columns}} for group, row in groups.items()]

    miss = _metres(result["miss_m"])
    return [*lines(figures), "",
            f"per family: n measured of those attempted; median hand-to-object distance; median distance of the "
            f"prediction to the expert's point, the share within {miss} and of hits (within {miss}; a release: letting "
            f"go there does the task), held-out wording beside training wording",
            *table(rows({**result["per_family"], "all": result["overall"]}, "family"), 1, units), "",
            "per task:", *table(rows(result["per_task"], "task"), 1, units), "",
            "--json lists every subtask"]


FORMATTERS: dict[str, Callable[[dict], list[str]]] = {
    "tasks": _tasks, "chains": _chains, "play": _play, "collect": _collect, "recover": _recover, "cache prune": _prune,
    "annotate stats": _stats, "predict affordance": _predict, "evaluate policy": _evaluate_policy,
    "evaluate affordance": _evaluate_affordance, "language check": _language_check,
}


def render(result: Mapping, command: str = "") -> str:
    """The result of `command` ("play", "cache prune", "train policy") as text for a terminal."""
    formatter = FORMATTERS.get(command)
    return "\n".join(formatter(dict(result)) if formatter is not None else lines(result))
