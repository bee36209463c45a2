"""The report as one self-contained HTML page, print-ready: A4 ``@page``, sections that start a
page where the PDF starts one, tables and figures never split across pages, a running status line.
No script, no web font, nothing fetched: the figures are PNG data URIs. Every text from the files
is escaped.
"""

from __future__ import annotations

import base64
import html

from . import fmt
from .layout import Section, document, is_hash, status_line, title_line

CSS = """
:root { --text: #1a1a1a; --muted: #555; --rule: #c8c8c8; --draft: #8a5a00; --signed: #1d5c2e;
        --space-1: 4px; --space-2: 8px; --space-3: 16px; --text-sm: 0.85rem; --text-lg: 1.4rem; }
body { font-family: "DejaVu Sans", Arial, Helvetica, sans-serif; color: var(--text); margin: 0 auto;
       max-width: 190mm; padding: var(--space-3); line-height: 1.4; font-size: 0.95rem; }
h1 { font-size: var(--text-lg); margin: 0 0 var(--space-1); }
h2 { font-size: 1.1rem; border-bottom: 1px solid var(--rule); padding-bottom: 2px;
     margin: var(--space-3) 0 var(--space-2); }
.status { font-weight: bold; padding: var(--space-1) var(--space-2); border: 2px solid; display: inline-block; }
.status.draft { color: var(--draft); } .status.signed { color: var(--signed); }
table { border-collapse: collapse; width: 100%; margin: var(--space-2) 0; font-size: var(--text-sm); }
th, td { border: 1px solid var(--rule); padding: 3px 6px; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
table.kv th { width: 38%; font-weight: normal; background: #f7f7f7; }
td.hash { font-family: "DejaVu Sans Mono", monospace; font-size: 0.75rem; word-break: break-all; }
pre.note { white-space: pre-wrap; font-family: inherit; border-left: 3px solid var(--rule);
           padding-left: var(--space-2); }
figure { margin: var(--space-2) 0; } figure img { width: 100%; height: auto; }
figcaption { font-size: var(--text-sm); color: var(--muted); }
footer { margin-top: var(--space-3); font-size: 0.75rem; color: var(--muted); }
@page { size: A4; margin: 15mm 14mm 18mm 14mm; }
@media print {
  body { max-width: none; padding: 0; font-size: 10pt; }
  section.page-break { break-before: page; page-break-before: always; }
  table, figure, pre.note, tr { break-inside: avoid; page-break-inside: avoid; }
  h2 { break-after: avoid; page-break-after: avoid; }
  a { color: inherit; text-decoration: none; }
}
"""


def _esc(text) -> str:
    return html.escape(str(text), quote=True)


def _block(block: tuple, figures: dict[str, bytes]) -> str:
    kind = block[0]
    if kind == "para":
        return f"<p>{_esc(block[1])}</p>"
    if kind == "text":
        return f'<pre class="note">{_esc(block[1])}</pre>'
    if kind == "kv":
        rows = "".join(f"<tr><th scope=\"row\">{_esc(k)}</th><td>{_esc(v)}</td></tr>" for k, v in block[1])
        return f'<table class="kv">{rows}</table>'
    if kind == "table":
        head = "".join(f'<th scope="col">{_esc(h)}</th>' for h in block[1])
        body = "".join("<tr>" + "".join(f'<td class="hash">{_esc(c)}</td>' if is_hash(c) else f"<td>{_esc(c)}</td>"
                                        for c in row) + "</tr>" for row in block[2])
        return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
    if kind == "figure":
        name, caption = block[1], block[2]
        png = figures.get(name)
        if png is None:
            return f"<p>(figure {_esc(name)} not drawn)</p>"
        src = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
        return (f'<figure id="figure-{_esc(name)}"><img src="{src}" alt="{_esc(caption)}">'
                f"<figcaption>{_esc(caption)}</figcaption></figure>")
    raise ValueError(f"unknown report block {kind!r}")


def _section(section: Section, figures: dict[str, bytes]) -> str:
    cls = ' class="page-break"' if section.page_break else ""
    body = "".join(_block(b, figures) for b in section.blocks)
    return f"<section{cls}><h2>{_esc(section.title)}</h2>{body}</section>"


def render_html(data: dict, figures: dict[str, bytes], entries: list[dict] | None = None,
                version_note: str | None = None) -> bytes:
    """The page (UTF-8 bytes). ``entries``: signatures and addenda to show; ``version_note``: a
    line under the status (which stored version this is, or that the files changed since)."""
    entries = entries or []
    status = status_line(entries)
    signed = any(e["kind"] == "signature" for e in entries)
    sections = "".join(_section(s, figures) for s in document(data, entries))
    extra = f"<p>{_esc(version_note)}</p>" if version_note else ""
    page = (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_esc(title_line(data))}</title><style>{CSS}</style></head><body>"
        f"<header><h1>{_esc(title_line(data))}</h1>"
        f'<p class="status {"signed" if signed else "draft"}">{_esc(status)}</p>{extra}</header>'
        f"<main>{sections}</main>"
        f"<footer>AIRGAIT control studio, session report ({_esc(data.get('format'))}); content fingerprint "
        f"{_esc(data.get('content_sha256') or fmt.DASH)}</footer></body></html>\n")
    return page.encode("utf-8")
