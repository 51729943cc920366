"""The paper's Table 1 side by side with ours, and the demo's report (Markdown and HTML).

The HTML is one self-contained page (inline CSS, figures referenced relative to the report) so it
opens from disk in any browser.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path

from racbf import atomic
from racbf.sim.metrics import TABLE1

METHODS = ("none", "worst_case", "even_split", "learned")
METHOD_TITLES = {
    "none": "No filter",
    "worst_case": "Worst-Case",
    "even_split": "Even-Split",
    "learned": "Learned γ (ours)",
}


def _fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "–"
    if unit == "count":
        return f"{value:.0f}"
    return f"{100 * value:.2f} %" if unit == "fraction" else f"{value:.2f}"


def table1_rows(closed_loop: dict) -> list[list[str]]:
    """Header + one row per metric: ours for every method, the paper's value in parentheses."""
    methods = [m for m in METHODS if m in closed_loop["methods"]]
    rows = [["Metric"] + [METHOD_TITLES[m] for m in methods]]
    for metric in TABLE1:
        row = [metric.title]
        for m in methods:
            ours = _fmt(closed_loop["methods"][m].get(metric.key), metric.unit)
            paper = metric.paper.get(m)
            row.append(ours if paper is None else f"{ours} (paper {_fmt(paper, metric.unit)})")
        rows.append(row)
    return rows


def markdown_table(rows: list[list[str]]) -> str:
    """Rows (first = header) as a GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)


def judge_note(closed_loop: dict) -> str:
    """How the collisions were judged (``closed_loop["judge"]``), in one paragraph; empty
    when the summary has no verdicts."""
    judge = closed_loop.get("judge")
    if not judge:
        return ""
    rss = " and by RSS (ad-rss)" if judge.get("rss") else ""
    return (
        f"Collisions by fault: each scenario's first ego collision, judged by RA-CBF "
        f"culpability (γ: {judge.get('gamma')}) over the {judge.get('window_s')} s before "
        f"first contact{rss}, one judge for every method; ego at fault + other at fault + "
        f"unclear = collision rate. Scenarios whose ego starts overlapping another box are "
        f"left out of every collision rate (row 'starts in collision'). "
        f"Rule: {judge.get('rule')}."
    )


def table1_markdown(closed_loop: dict) -> str:
    """``closed_loop.md``: Table 1 laid out like the paper's, with the paper's numbers beside ours."""
    head = (
        f"# Closed-loop results ({closed_loop['scenarios']} scenarios, "
        f"{closed_loop['horizon_s']} s at {1 / closed_loop['dt']:.0f} Hz)\n\n"
    )
    note = (
        "\n\nPaper values (in parentheses) are from Table 1 of Cosner et al. (ICRA 2023): "
        "120 nuScenes scenes with BITS traffic; ours come from the scenario set named above, "
        "so compare the pattern across methods, not the absolute numbers.\n"
    )
    judged = judge_note(closed_loop)
    return (
        head + markdown_table(table1_rows(closed_loop)) + note + (f"\n{judged}\n" if judged else "")
    )


@dataclass
class ReportContent:
    """Everything the demo report shows.

    Attributes:
        title: page title.   closed_loop: the ``closed_loop.json`` dict.
        forensics: the ``forensics.json`` dict.   figures: (caption, path relative to the report).
        steps: (step name, seconds, one-line summary) in the order run.   config: what was run.
    """

    title: str
    closed_loop: dict
    forensics: dict
    figures: list[tuple[str, str]] = field(default_factory=list)
    steps: list[tuple[str, float, str]] = field(default_factory=list)
    config: dict = field(default_factory=dict)


def _forensics_rows(forensics: dict) -> list[list[str]]:
    rows = [["Scene", "Agents", "First contact (s)", "Culpable (RA-CBF)", "Margin", "RSS"]]
    for crash in forensics.get("crashes", []):
        rss = crash.get("rss")
        rss_text = (
            rss.get("responsible", rss.get("verdict", "–")) if isinstance(rss, dict) else str(rss)
        )
        margin = crash.get("margin")
        rows.append(
            [
                str(crash.get("scene")),
                " vs ".join(map(str, crash.get("agents", []))),
                f"{crash.get('time', float('nan')):.1f}",
                str(crash.get("culpable")),
                "–" if margin is None else f"{margin:.2f}",
                str(rss_text),
            ]
        )
    return rows


def report_markdown(content: ReportContent) -> str:
    """The report as Markdown."""
    parts = [
        f"# {content.title}",
        "",
        "## Table 1: closed-loop comparison",
        "",
        markdown_table(table1_rows(content.closed_loop)),
        "",
        "Paper values in parentheses (120 nuScenes scenes, BITS traffic).",
        "",
        judge_note(content.closed_loop),
        "",
        "## Forensic verdicts",
        "",
        markdown_table(_forensics_rows(content.forensics)),
        "",
    ]
    for crash in content.forensics.get("crashes", []):
        if crash.get("reasoning"):
            parts += [f"- **{crash.get('scene')}**: {crash['reasoning']}"]
    parts += ["", "## Figures", ""]
    parts += [f"![{cap}]({path})\n\n*{cap}*\n" for cap, path in content.figures]
    parts += [
        "## What was run",
        "",
        markdown_table(
            [["Step", "Seconds", "Result"]] + [[s, f"{t:.1f}", r] for s, t, r in content.steps]
        ),
        "",
    ]
    total = sum(t for _, t, _ in content.steps)
    parts += [
        f"Total: {total:.1f} s.",
        "",
        "```",
        *(f"{k}: {v}" for k, v in content.config.items()),
        "```",
        "",
    ]
    return "\n".join(parts)


def _html_table(rows: list[list[str]], css_class: str) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0])
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows[1:]
    )
    return f'<table class="{css_class}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;
color:#222}table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #bbb;padding:.35em
.6em;text-align:left}th{background:#eef}figure{margin:1.5em 0}img{max-width:100%;
border:1px solid #ddd}figcaption{color:#555;font-size:.9em}code,pre{background:#f6f6f6}"""


def report_html(content: ReportContent) -> str:
    """The report as one HTML page."""
    esc = html.escape
    figures = "".join(
        f'<figure><img src="{esc(path)}" alt="{esc(cap)}">'
        f"<figcaption>{esc(cap)}</figcaption></figure>"
        for cap, path in content.figures
    )
    reasons = "".join(
        f"<li><b>{esc(str(c.get('scene')))}</b>: {esc(c['reasoning'])}</li>"
        for c in content.forensics.get("crashes", [])
        if c.get("reasoning")
    )
    steps = [["Step", "Seconds", "Result"]] + [[s, f"{t:.1f}", r] for s, t, r in content.steps]
    config = esc("\n".join(f"{k}: {v}" for k, v in content.config.items()))
    total = sum(t for _, t, _ in content.steps)
    return (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>{esc(content.title)}</title><style>{_CSS}</style></head><body>"
        f"<h1>{esc(content.title)}</h1>"
        f"<h2>Table 1: closed-loop comparison</h2>"
        f"{_html_table(table1_rows(content.closed_loop), 'table1')}"
        f"<p>Paper values in parentheses (120 nuScenes scenes, BITS traffic).</p>"
        f"<p>{esc(judge_note(content.closed_loop))}</p>"
        f"<h2>Forensic verdicts</h2>{_html_table(_forensics_rows(content.forensics), 'forensics')}"
        f"<ul>{reasons}</ul><h2>Figures</h2>{figures}"
        f"<h2>What was run</h2>{_html_table(steps, 'steps')}<p>Total: {total:.1f} s.</p>"
        f"<pre>{config}</pre></body></html>"
    )


def write_report(content: ReportContent, out_dir: Path) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` into ``out_dir``; returns their paths."""
    md, page = out_dir / "report.md", out_dir / "report.html"
    atomic.write_text(md, report_markdown(content))
    atomic.write_text(page, report_html(content))
    return md, page
