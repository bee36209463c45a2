"""The report as a PDF, made on the server with ReportLab (README, Dependencies, says why).

A4, the same sections as the HTML page (:mod:`app.reports.layout`), a running header (the title and
the status: DRAFT or who signed) and footer (page n of m, the content fingerprint) on every page.
Text is set in DejaVu Sans, the TrueType font matplotlib ships (so every character a name or a
note may hold is printable and nothing depends on the system's fonts); ReportLab embeds the subset
with its Unicode map, so the text can be extracted (tests read it back). Made with ReportLab's
``invariant`` flag: the same data, figures and entries give the same bytes.
"""

from __future__ import annotations

import io
from pathlib import Path
from xml.sax.saxutils import escape

from .layout import Section, document, is_hash, status_line, title_line

FONT, FONT_BOLD, FONT_MONO = "AirgaitSans", "AirgaitSans-Bold", "AirgaitMono"
_FONTS_READY = False


def _register_fonts() -> None:
    """DejaVu Sans (regular, bold, mono) from matplotlib's own data folder, registered once."""
    global _FONTS_READY
    if _FONTS_READY:
        return
    import matplotlib
    from reportlab.pdfbase import pdfmetrics
    from reportlab.pdfbase.ttfonts import TTFont

    folder = Path(matplotlib.get_data_path()) / "fonts" / "ttf"
    for name, file in ((FONT, "DejaVuSans.ttf"), (FONT_BOLD, "DejaVuSans-Bold.ttf"), (FONT_MONO, "DejaVuSansMono.ttf")):
        pdfmetrics.registerFont(TTFont(name, str(folder / file)))
    pdfmetrics.registerFontFamily(FONT, normal=FONT, bold=FONT_BOLD, italic=FONT, boldItalic=FONT_BOLD)
    _FONTS_READY = True


def _styles():
    from reportlab.lib.styles import ParagraphStyle

    base = ParagraphStyle("body", fontName=FONT, fontSize=9, leading=11.5, spaceAfter=3)
    return {
        "body": base,
        "cell": ParagraphStyle("cell", parent=base, fontSize=8, leading=10, spaceAfter=0),
        "head": ParagraphStyle("headcell", parent=base, fontName=FONT_BOLD, fontSize=8, leading=10, spaceAfter=0),
        "mono": ParagraphStyle("mono", parent=base, fontName=FONT_MONO, fontSize=7, leading=9, spaceAfter=0),
        "note": ParagraphStyle("note", parent=base, leftIndent=8, borderPadding=(0, 0, 0, 4)),
        "h1": ParagraphStyle("h1", parent=base, fontName=FONT_BOLD, fontSize=14, leading=17, spaceAfter=4),
        "h2": ParagraphStyle("h2", parent=base, fontName=FONT_BOLD, fontSize=11, leading=14, spaceBefore=8,
                             spaceAfter=4),
        "status": ParagraphStyle("status", parent=base, fontName=FONT_BOLD, fontSize=10, leading=13),
        "caption": ParagraphStyle("caption", parent=base, fontSize=8, leading=10),
    }


def _p(text: str, style):
    from reportlab.platypus import Paragraph

    return Paragraph(escape(str(text)).replace("\n", "<br/>"), style)


MAX_CELL_CHARS = 2000


def _cell_text(value) -> str:
    """A table cell's text, at most :data:`MAX_CELL_CHARS` (a cell is a line of a table: longer text
    from a file is cut, saying how much; notes and addenda are paragraphs, never cut)."""
    text = str(value)
    if len(text) <= MAX_CELL_CHARS:
        return text
    return f"{text[:MAX_CELL_CHARS]}... ({len(text) - MAX_CELL_CHARS} more characters in the session's files)"


def _widths(rows: list[list], width: float) -> list[float]:
    """Column widths in proportion to each column's longest text (a word's length at least), so that
    short columns stay narrow and long ones wrap least."""
    n = max(len(r) for r in rows)
    need = [min(max(len(str(r[i])) if i < len(r) else 0 for r in rows), 60) + 4 for i in range(n)]
    return [width * x / sum(need) for x in need]


def _table(rows: list[list], header: bool, widths, styles):
    from reportlab.lib import colors
    from reportlab.platypus import Table, TableStyle

    cells = [[_p(_cell_text(c), styles["mono"] if is_hash(c) else
                 (styles["head"] if header and r == 0 else styles["cell"])) for c in row]
             for r, row in enumerate(rows)]
    # A row taller than a page (a long text from a file) is split across pages, not refused.
    table = Table(cells, colWidths=widths, repeatRows=1 if header else 0, hAlign="LEFT", splitInRow=1)
    style = [("GRID", (0, 0), (-1, -1), 0.4, colors.HexColor("#c8c8c8")),
             ("VALIGN", (0, 0), (-1, -1), "TOP"),
             ("LEFTPADDING", (0, 0), (-1, -1), 3), ("RIGHTPADDING", (0, 0), (-1, -1), 3),
             ("TOPPADDING", (0, 0), (-1, -1), 2), ("BOTTOMPADDING", (0, 0), (-1, -1), 2)]
    if header:
        style.append(("BACKGROUND", (0, 0), (-1, 0), colors.HexColor("#f0f0f0")))
    else:
        style.append(("BACKGROUND", (0, 0), (0, -1), colors.HexColor("#f7f7f7")))
    table.setStyle(TableStyle(style))
    return table


def _flowables(sections: list[Section], figures: dict[str, bytes], width: float, styles) -> list:
    from reportlab.platypus import CondPageBreak, Image, KeepTogether, PageBreak, Spacer

    story: list = []
    for section in sections:
        if section.page_break:
            story.append(PageBreak())
        else:
            story.append(CondPageBreak(60))  # a heading never alone at the foot of a page
        story.append(_p(section.title, styles["h2"]))
        for block in section.blocks:
            kind = block[0]
            if kind == "para":
                story.append(_p(block[1], styles["body"]))
            elif kind == "text":
                story.append(_p(block[1], styles["note"]))
            elif kind == "kv":
                story.append(_table([list(r) for r in block[1]], False, [0.38 * width, 0.62 * width], styles))
                story.append(Spacer(1, 4))
            elif kind == "table":
                rows = [block[1], *block[2]]
                story.append(_table(rows, True, _widths(rows, width), styles))
                story.append(Spacer(1, 4))
            elif kind == "figure":
                png = figures.get(block[1])
                if png is None:
                    story.append(_p(f"(figure {block[1]} not drawn)", styles["body"]))
                    continue
                from reportlab.lib.utils import ImageReader

                w_px, h_px = ImageReader(io.BytesIO(png)).getSize()
                image = Image(io.BytesIO(png), width=width, height=width * h_px / w_px)
                story.append(KeepTogether([image, _p(block[2], styles["caption"])]))
            else:
                raise ValueError(f"unknown report block {kind!r}")
    return story


def render_pdf(data: dict, figures: dict[str, bytes], entries: list[dict] | None = None) -> bytes:
    """The PDF (bytes) of the report ``data`` with its ``figures`` (PNG bytes by name) and the
    signatures and addenda ``entries`` it shows."""
    from reportlab.lib.pagesizes import A4
    from reportlab.lib.units import mm
    from reportlab.pdfgen.canvas import Canvas
    from reportlab.platypus import SimpleDocTemplate

    _register_fonts()
    entries = entries or []
    styles = _styles()
    title = title_line(data)
    status = status_line(entries)
    fingerprint = data.get("content_sha256") or ""

    class NumberedCanvas(Canvas):
        """Pages kept until the end, so that each footer can say "page n of m"."""

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self._pages: list[dict] = []

        def showPage(self):
            self._pages.append(dict(self.__dict__))
            self._startPage()

        def save(self):
            total = len(self._pages)
            for page in self._pages:
                self.__dict__.update(page)
                self._decorate(total)
                super().showPage()
            super().save()

        def _decorate(self, total: int) -> None:
            w, h = A4
            self.setFont(FONT, 7.5)
            self.setFillGray(0.3)
            self.drawString(14 * mm, h - 10 * mm, title)
            self.drawRightString(w - 14 * mm, h - 10 * mm, status)
            self.drawString(14 * mm, 9 * mm, f"content fingerprint {fingerprint}")
            self.drawRightString(w - 14 * mm, 9 * mm, f"page {self._pageNumber} of {total}")

    buffer = io.BytesIO()
    signers = sorted({e["display_name"] for e in entries})
    doc = SimpleDocTemplate(buffer, pagesize=A4, leftMargin=14 * mm, rightMargin=14 * mm, topMargin=16 * mm,
                            bottomMargin=16 * mm, title=title, author=", ".join(signers) or "draft",
                            subject=f"AIRGAIT session {data['session_id']}: {status}",
                            creator="airgait control studio", invariant=1)
    story = [_p(title, styles["h1"]), _p(status, styles["status"])]
    story += _flowables(document(data, entries), figures, doc.width, styles)
    doc.build(story, canvasmaker=NumberedCanvas)
    return buffer.getvalue()
