"""Rendering a report: a list of blocks to Markdown and to self-contained HTML.

A block is a tuple: ``("h", level, text)``, ``("p", text)``, ``("list", items)``,
``("table", rows)`` (first row the header, cells text) or ``("img", png_name, caption)``
(a figure in ``figures/``; the HTML embeds the PNG base64, the Markdown links it and its SVG).
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

import numpy as np


def fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            return "-"
        if v == 0:
            return "0"
        return f"{v:.3g}" if 1e-3 <= abs(v) < 1e4 else f"{v:.2e}"
    return str(v)


def table_rows(df, cols, rate_cols=()) -> list[list[str]]:
    out = [list(cols)]
    for _, r in df.iterrows():
        out.append([(f"{100 * r[c]:.0f}%" if np.isfinite(r[c]) else "n/a") if c in rate_cols else fmt(r[c])
                    for c in cols])
    return out


def render_md(blocks) -> str:
    lines = []
    for b in blocks:
        if b[0] == "h":
            lines += ["#" * b[1] + " " + b[2], ""]
        elif b[0] == "p":
            lines += [b[1], ""]
        elif b[0] == "list":
            lines += [f"- {item}" for item in b[1]] + [""]
        elif b[0] == "table":
            rows = [[c.replace("|", "/") for c in r] for r in b[1]]
            lines.append("| " + " | ".join(rows[0]) + " |")
            lines.append("|" + "---|" * len(rows[0]))
            lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
            lines.append("")
        elif b[0] == "img":
            lines += [f"![{b[2]}](figures/{b[1]})", "", f"*{b[2]}* ([SVG](figures/"
                      f"{re.sub(r'.png$', '.svg', b[1])}))", ""]
    return "\n".join(lines)


def render_html(blocks, figdir: Path, title: str) -> str:
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;font-size:12px;margin:0.5em 0}"
             "td,th{border:1px solid #ccc;padding:2px 6px;text-align:left}"
             "img{max-width:100%}figcaption{font-size:12px;color:#444}</style></head><body>"]
    for b in blocks:
        if b[0] == "h":
            parts.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
        elif b[0] == "p":
            parts.append(f"<p>{html.escape(b[1])}</p>")
        elif b[0] == "list":
            parts.append("<ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in b[1]) + "</ul>")
        elif b[0] == "table":
            head = "".join(f"<th>{html.escape(c)}</th>" for c in b[1][0])
            body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
                           for r in b[1][1:])
            parts.append(f"<table><tr>{head}</tr>{body}</table>")
        elif b[0] == "img":
            data = base64.b64encode((figdir / b[1]).read_bytes()).decode()
            parts.append(f"<figure><img src='data:image/png;base64,{data}' alt='{html.escape(b[2])}'>"
                         f"<figcaption>{html.escape(b[2])}</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts)
