"""Reading a plan out of a language model's completion, against a whitelist; nothing in it is ever executed.

Each line is parsed with Python's `ast` as one expression and must be a call of the skill API
(planning/api.py) by its bare name with quoted literal arguments that name known objects, places,
colours or sides. Anything else (an import, an assignment, attribute access, a name, a nested call, a
call outside the API, an unknown object) rejects the whole plan with the offending line. The plan ends
at the stop marker; blank lines, comments and code fences are skipped, a repeated `state = ...` line
before the first call is the prompt echoed, and one after the calls is the next example beginning. A
completion longer than any plan, or one cut off at its length limit, is refused: an endless answer
never becomes a plan. A line with a control character, a lone surrogate or a character that hides or reorders
text is refused naming it, and every name a message quotes shows its non-ASCII characters' code points, so a
look-alike (a Cyrillic `с` for the `c` of close_drawer) does not read as the real name.
"""

from __future__ import annotations

import ast

from hulc2_app.planning.api import API_CALLS, OBJECTS, STOP, VALUES, PlanError, SkillCall
from hulc2_app.untrusted import code_points, visible

MAX_CALLS = 30  # far more than any instruction needs (the longest catalog chain is 5 tasks)
MAX_CHARS = 4000
MAX_LINE_CHARS = 200


class PlanParseError(PlanError):
    """A completion that is not a plan in the skill API; `line` is the offending line (1-based) and `text` it."""

    def __init__(self, line: int, text: str, reason: str) -> None:
        shown = text if len(text) <= 80 else text[:77] + "..."
        super().__init__(f"line {line} of the plan, {shown!r}: {reason}")
        self.line, self.text, self.reason = line, text, reason


def parse_plan(text: str, complete: bool = True) -> list[SkillCall]:
    """The skill calls of a completion, in order; PlanParseError naming the first line that is not one.
    complete=False: the model stopped at its length limit, so the answer is refused unless it reached the
    stop marker."""
    calls: list[SkillCall] = []
    used = 0
    lines = text.splitlines()
    for number, raw in enumerate(lines, 1):
        used += len(raw) + 1
        line = raw.strip()
        if used > MAX_CHARS:
            raise PlanParseError(number, line, f"the answer is longer than {MAX_CHARS} characters without ending "
                                               f"({STOP!r}); no plan is that long")
        if line.startswith(STOP):
            return calls
        if not line or line.startswith(("#", "```")):
            continue
        if line.replace(" ", "").startswith("state="):
            if calls:
                return calls  # the model went on with a next example
            continue
        if len(calls) == MAX_CALLS:
            raise PlanParseError(number, line, f"more than {MAX_CALLS} calls without ending ({STOP!r}); the answer "
                                               "does not stop")
        calls.append(parse_line(line, number))
    if not complete:
        last = lines[-1].strip() if lines else ""
        raise PlanParseError(len(lines), last, f"the answer was cut off at its length limit before {STOP!r}")
    return calls


def parse_line(line: str, number: int = 1) -> SkillCall:
    """One line as a skill call, or PlanParseError saying why it is not one."""
    if len(line) > MAX_LINE_CHARS:
        raise PlanParseError(number, line, f"longer than {MAX_LINE_CHARS} characters; a skill call is one short line")
    hidden = sorted({c for c in line if visible(c) != c and c != "\t"})
    if hidden:  # a lone surrogate cannot even be encoded for the parser; the others read as other text
        raise PlanParseError(number, line, f"it contains {', '.join(code_points(c) for c in hidden)}: control "
                                           "characters, lone surrogates and characters that hide or reorder text "
                                           "cannot be in a skill call")
    try:
        node = ast.parse(line, mode="eval").body
    except SyntaxError:
        raise PlanParseError(number, line, _statement(line)) from None
    if not isinstance(node, ast.Call):
        raise PlanParseError(number, line, f"{_kind(node)}, not a skill call")
    if isinstance(node.func, ast.Attribute):
        raise PlanParseError(number, line, "attribute access is not allowed; call a skill by its name")
    if not isinstance(node.func, ast.Name):
        raise PlanParseError(number, line, "only skills of the API can be called, by their names")
    name = node.func.id
    if name not in API_CALLS:
        raise PlanParseError(number, line, f"{code_points(name)} is not a skill of the API (known: {', '.join(API_CALLS)})")
    params = API_CALLS[name]
    values: dict[str, str] = {}
    for param, arg in zip(params, node.args, strict=False):
        values[param] = _literal(arg, number, line)
    if len(node.args) > len(params):
        raise PlanParseError(number, line, f"{name} takes {_count(params)}, not {len(node.args) + len(node.keywords)}")
    for keyword in node.keywords:
        if keyword.arg not in params or keyword.arg in values:
            shown = code_points(keyword.arg) if keyword.arg else "**"
            raise PlanParseError(number, line, f"{name} takes {_count(params)}; {shown} is not one")
        values[keyword.arg] = _literal(keyword.value, number, line)
    if len(values) != len(params):
        raise PlanParseError(number, line, f"{name} takes {_count(params)}")
    args = []
    for param in params:
        value = values[param].strip().lower().replace(" ", "_")
        if param in ("obj", "on") and f"{value}_block" in OBJECTS:
            value = f"{value}_block"  # a block named by its colour
        if value not in VALUES[param]:
            what = "object" if param in ("obj", "on") else "place" if param == "loc" else param
            raise PlanParseError(number, line, f"unknown {what} '{code_points(values[param])}' "
                                               f"(known: {', '.join(VALUES[param])})")
        args.append(value)
    return SkillCall(name, tuple(args), number)


def _literal(node: ast.expr, number: int, line: str) -> str:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    raise PlanParseError(number, line, "arguments must be quoted names of objects, places, colours or sides")


def _count(params: tuple[str, ...]) -> str:
    return f"{len(params)} argument{'s' if len(params) != 1 else ''} ({', '.join(params)})" if params else "no arguments"


def _statement(line: str) -> str:
    """Why a line that is not an expression was refused."""
    try:
        statement = ast.parse(line).body[0]
    except SyntaxError:
        return "not valid Python; a plan line is one skill call"
    if isinstance(statement, ast.Import | ast.ImportFrom):
        return "imports are not allowed; a plan line is one skill call"
    return f"{type(statement).__name__.lower()} statements are not allowed; a plan line is one skill call"


def _kind(node: ast.expr) -> str:
    if isinstance(node, ast.Attribute):
        return "attribute access"
    if isinstance(node, ast.Name):
        return f"a bare name ({code_points(node.id)})"
    return f"an expression ({type(node).__name__})"
