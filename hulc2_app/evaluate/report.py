"""The benchmark's results as a researcher reports them: success at 1..5 tasks in a row as a bar chart, the
average length, a per-task table and the failures by cause, agents side by side.

`markdown(summaries)` is the terminal's and the .md report's text; `write_report` writes a self-contained
HTML page (the chart inline as SVG) or a Markdown file with the chart beside it as an SVG file.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path

from hulc2_app.evaluate.benchmark import label
from hulc2_app.evaluate.failures import CAUSES
from hulc2_app.evaluate.paraphrases import EvaluationError
from hulc2_app.tasks.catalog import CATALOG

REPORT_SUFFIXES = (".html", ".md")
_COLOURS = ("#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948", "#b07aa1", "#9c755f")


def _pct(rate: float) -> str:
    return f"{100 * rate:.0f}%"


def markdown(summaries: Sequence[dict]) -> str:
    """Tables in Markdown (they read as plain text too): chains, then tasks, then failures."""
    names = [label(s) for s in summaries]
    lengths = sorted({len(s["success_at"]) for s in summaries})
    k = max(lengths) if lengths else 0
    lines = ["| agent | chains | " + " | ".join(f"{i} in a row" for i in range(1, k + 1)) + " | avg. length | s/chain |",
             "|---|---|" + "---|" * k + "---|---|"]
    for name, s in zip(names, summaries, strict=True):
        rates = [_pct(s["success_at"][str(i)]) if str(i) in s["success_at"] else "-" for i in range(1, k + 1)]
        seconds = s.get("chain_seconds_median")
        lines.append(f"| {name} | {s['chains']} | " + " | ".join(rates) + f" | **{s['average_length']:.2f}** | "
                     + (f"{seconds:.1f}" if seconds is not None else "-") + " |")
    tasks = [t.name for t in CATALOG if any(t.name in s["tasks"] for s in summaries)]
    lines += ["", "| task | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for task in tasks:
        cells = []
        for s in summaries:
            entry = s["tasks"].get(task)
            cells.append(f"{entry['successes']}/{entry['attempts']}" if entry else "-")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    causes = [c for c in CAUSES if any(c in s["failures"] for s in summaries)]
    if causes:
        lines += ["", "| failed subtasks by cause | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for cause in causes:
            lines.append(f"| {cause} | " + " | ".join(str(s["failures"].get(cause, 0)) for s in summaries) + " |")
    return "\n".join(lines) + "\n"


def chart_svg(summaries: Sequence[dict], width: int = 560, height: int = 260) -> str:
    """Grouped bars: for each k in 1..5, each agent's share of chains with k tasks done in a row."""
    k = max((len(s["success_at"]) for s in summaries), default=0)
    left, bottom, top = 40, 40, 16
    plot_w, plot_h = width - left - 10, height - bottom - top
    group = plot_w / max(k, 1)
    bar = group * 0.8 / max(len(summaries), 1)
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height + 18 * len(summaries)}" '
             f'font-family="sans-serif" font-size="11">']
    for tick in range(0, 101, 25):
        y = top + plot_h * (1 - tick / 100)
        parts.append(f'<line x1="{left}" x2="{width - 10}" y1="{y:.1f}" y2="{y:.1f}" stroke="#ddd"/>'
                     f'<text x="{left - 4}" y="{y + 4:.1f}" text-anchor="end">{tick}%</text>')
    for i in range(k):
        x0 = left + i * group + group * 0.1
        parts.append(f'<text x="{left + (i + 0.5) * group:.1f}" y="{top + plot_h + 16}" text-anchor="middle">'
                     f'{i + 1} in a row</text>')
        for j, s in enumerate(summaries):
            rate = s["success_at"].get(str(i + 1), 0.0)
            h = plot_h * rate
            parts.append(f'<rect x="{x0 + j * bar:.1f}" y="{top + plot_h - h:.1f}" width="{bar * 0.92:.1f}" '
                         f'height="{h:.1f}" fill="{_COLOURS[j % len(_COLOURS)]}"><title>{html.escape(label(s))}: '
                         f'{_pct(rate)}</title></rect>')
    for j, s in enumerate(summaries):
        y = height + 18 * j
        parts.append(f'<rect x="{left}" y="{y - 9}" width="10" height="10" fill="{_COLOURS[j % len(_COLOURS)]}"/>'
                     f'<text x="{left + 16}" y="{y}">{html.escape(label(s))}: average length '
                     f'{s["average_length"]:.2f}</text>')
    parts.append("</svg>")
    return "\n".join(parts)


def write_report(summaries: Sequence[dict], path: str | Path) -> list[Path]:
    """Write the report (.html: one self-contained page; .md: the tables and path.svg beside it); the files."""
    path = Path(path)
    if path.suffix not in REPORT_SUFFIXES:
        raise EvaluationError(f"a report is {' or '.join(REPORT_SUFFIXES)}, not {path.name!r}")
    if not summaries:
        raise EvaluationError("no results to report")
    path.parent.mkdir(parents=True, exist_ok=True)
    first = summaries[0]
    intro = (f"{first['chains']} chains of {len(first['success_at'])} subtasks from seed {first['seed']}, "
             f"{first['max_steps']} steps per subtask after the model-based approach, wordings: "
             f"{first['paraphrases'] if isinstance(first['paraphrases'], str) else 'a paraphrase file'}.")
    if path.suffix == ".md":
        svg = path.with_suffix(".svg")
        svg.write_text(chart_svg(summaries))
        path.write_text(f"# Long-horizon benchmark\n\n{intro}\n\n![success at 1..5 in a row]({svg.name})\n\n"
                        f"{markdown(summaries)}")
        return [path, svg]
    table = _markdown_to_html(markdown(summaries))
    path.write_text("<!doctype html><html><head><meta charset='utf-8'><title>hulc2-app benchmark</title>"
                    "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto}table{border-collapse:collapse;"
                    "margin:1em 0}td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}"
                    "td:first-child,th:first-child{text-align:left}</style></head><body>"
                    f"<h1>Long-horizon benchmark</h1><p>{html.escape(intro)}</p>{chart_svg(summaries)}{table}"
                    "</body></html>\n")
    return [path]


def _markdown_to_html(text: str) -> str:
    """The tables markdown() writes, as HTML tables (nothing else is in that text)."""
    out, rows = [], []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            if not line.startswith("|---"):
                rows.append([c.strip().replace("**", "") for c in line.strip("|").split("|")])
            continue
        if rows:
            head, *body = rows
            out.append("<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in head) + "</tr>"
                       + "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in body)
                       + "</table>")
            rows = []
    return "".join(out)
