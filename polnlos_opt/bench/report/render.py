"""Rendering a report: a list of blocks to Markdown and to self-contained HTML.

A block is a tuple: ``("h", level, text)``, ``("p", text)``, ``("list", items)``,
``("table", rows)`` (first row the header, cells text), ``("img", png_name, caption)`` (a
figure in ``figures/``; the HTML embeds the PNG base64, the Markdown links it and its SVG),
``("section", anchor, title, blocks, folded)`` (a titled part of the page: an ``<h2>``, or an
``<h3>`` when nested, and a ``<details>`` element closed by default when ``folded``) and
``("toc",)`` (the table of contents: links to every section). Text may mark ``**bold**``.
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

import numpy as np

#: the page's content width is 1100 px minus padding; figures are drawn no wider (charts.py)
CSS = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:0 1em 2em;"
       "line-height:1.35}"
       "table{border-collapse:collapse;font-size:13px;margin:0.5em 0}"
       "td,th{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}"
       "th{background:#f2f2f2}"
       "img{max-width:100%}figure{margin:0.8em 0}figcaption{font-size:13px;color:#333}"
       "details{margin:0.3em 0;border-top:1px solid #ddd}"
       "summary{cursor:pointer;padding:0.3em 0}summary>h2,summary>h3{display:inline}"
       "nav ul{columns:2;font-size:14px;margin:0.3em 0}"
       ".verdict td:nth-child(3){font-weight:bold}")
#: opens the folded section a link of the table of contents points to
SCRIPT = ("function openTarget(){var id=decodeURIComponent(location.hash.slice(1));"
          "var e=id&&document.getElementById(id);"
          "for(;e;e=e.parentElement){if(e.tagName==='DETAILS'){e.open=true;}}}"
          "window.addEventListener('hashchange',openTarget);"
          "document.addEventListener('DOMContentLoaded',openTarget);")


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


def sections(blocks, depth: int = 0) -> list[tuple[int, str, str]]:
    """(depth, anchor, title) of every section, in page order."""
    out = []
    for b in blocks:
        if b[0] == "section":
            out.append((depth, b[1], b[2]))
            out += sections(b[3], depth + 1)
    return out


def render_md(blocks, level: int = 2) -> str:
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
        elif b[0] == "section":
            lines += ["#" * level + " " + b[2], "", render_md(b[3], level + 1)]
        elif b[0] == "toc":
            lines += ["Contents: " + " / ".join(t for d, _, t in sections(blocks) if d == 0), ""]
    return "\n".join(lines)


def inline_html(text: str) -> str:
    """Escaped text with ``**bold**`` as <strong>; long scenario names may wrap after '|'."""
    return re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>",
                  html.escape(text)).replace("|", "|<wbr>")


def _html_blocks(blocks, figdir: Path, level: int, toc) -> list[str]:
    parts = []
    for b in blocks:
        if b[0] == "h":
            parts.append(f"<h{b[1]}>{inline_html(b[2])}</h{b[1]}>")
        elif b[0] == "p":
            parts.append(f"<p>{inline_html(b[1])}</p>")
        elif b[0] == "list":
            parts.append("<ul>" + "".join(f"<li>{inline_html(i)}</li>" for i in b[1]) + "</ul>")
        elif b[0] == "table":
            cls = f" class='{b[2]}'" if len(b) > 2 else ""
            head = "".join(f"<th>{inline_html(c)}</th>" for c in b[1][0])
            body = "".join("<tr>" + "".join(f"<td>{inline_html(c)}</td>" for c in r) + "</tr>"
                           for r in b[1][1:])
            parts.append(f"<table{cls}><tr>{head}</tr>{body}</table>")
        elif b[0] == "img":
            data = base64.b64encode((figdir / b[1]).read_bytes()).decode()
            parts.append(f"<figure><img src='data:image/png;base64,{data}' "
                         f"alt='figure {html.escape(Path(b[1]).stem, quote=True)}'>"
                         f"<figcaption>{inline_html(b[2])}</figcaption></figure>")
        elif b[0] == "section":
            _, anchor, title, inner, folded = b
            h = f"<h{level}>{inline_html(title)}</h{level}>"
            body = "\n".join(_html_blocks(inner, figdir, level + 1, toc))
            if folded:
                parts.append(f"<details id='{anchor}'><summary>{h}</summary>\n{body}\n</details>")
            else:
                parts.append(f"<section id='{anchor}'>{h}\n{body}\n</section>")
        elif b[0] == "toc":
            items = "".join(f"<li><a href='#{a}'>{html.escape(t)}</a></li>"
                            for d, a, t in toc if d == 0)
            parts.append(f"<nav><strong>Contents</strong><ul>{items}</ul></nav>")
    return parts


def render_html(blocks, figdir: Path, title: str) -> str:
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<title>{html.escape(title)}</title><style>{CSS}</style>"
             f"<script>{SCRIPT}</script></head><body>"]
    parts += _html_blocks(blocks, figdir, 2, sections(blocks))
    parts.append("</body></html>")
    return "\n".join(parts)
