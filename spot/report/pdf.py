"""The PDF twin of report.md, laid out with ReportLab (pure Python wheels, no system libraries)."""
from __future__ import annotations

import io
import re
from pathlib import Path

import pandas as pd
from reportlab.lib import colors
from reportlab.lib.pagesizes import A4, landscape
from reportlab.lib.styles import getSampleStyleSheet
from reportlab.lib.units import cm
from reportlab.platypus import Image, Paragraph, SimpleDocTemplate, Spacer, Table, TableStyle

from spot.runs import atomic_write_bytes


def _inline(text: str) -> str:
    """Markdown's `code` and **bold** to ReportLab's inline markup; <br> kept."""
    text = str(text).replace("&", "&amp;").replace("<br>", "\n")
    text = text.replace("<", "&lt;").replace(">", "&gt;").replace("\n", "<br/>")
    text = re.sub(r"`([^`]+)`", r"<font face='Courier'>\1</font>", text)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", text)


def _grid(table: pd.DataFrame, style) -> Table:
    header = [table.index.name or "", *table.columns]
    body = [[Paragraph(_inline(index), style), *(Paragraph(_inline(v), style) for v in row)]
            for index, row in zip(table.index, table.itertuples(index=False), strict=True)]
    grid = Table([[Paragraph(f"<b>{_inline(h)}</b>", style) for h in header], *body],
                 repeatRows=1)
    grid.setStyle(TableStyle([("GRID", (0, 0), (-1, -1), 0.25, colors.grey),
                              ("BACKGROUND", (0, 0), (-1, 0), colors.whitesmoke),
                              ("VALIGN", (0, 0), (-1, -1), "TOP")]))
    return grid


def _figure(path: Path, caption: str, small) -> list:
    image = Image(str(path))
    scale = min(1.0, 24 * cm / image.drawWidth, 17 * cm / image.drawHeight)
    image.drawWidth, image.drawHeight = image.drawWidth * scale, image.drawHeight * scale
    return [image, Paragraph(_inline(caption), small), Spacer(1, 6)]


def _across_rows(context: dict, styles, small) -> list:
    """The statistics across rows, as report.md has them."""
    from spot.report import stats

    story = []
    result = context.get("stats_tables")
    if context.get("stats"):
        story += [Spacer(1, 6), Paragraph("Across rows", styles["Heading3"]),
                  Paragraph(_inline(context["stats_note"]), small), Spacer(1, 4),
                  _grid(stats.estimates_table(result), small), Spacer(1, 6)]
        if result.improvement is not None:
            story += [Paragraph(_inline(context["improvement_note"]), small), Spacer(1, 4),
                      _grid(stats.improvement_table(result), small), Spacer(1, 6)]
        story += _figure(context["out"] / context["stats_figure"], context["stats_caption"],
                         small)
        story += [Paragraph(_inline(context["stats_conclusion"]), small)]
    if context.get("stats_left_out"):
        story += [Spacer(1, 4), Paragraph(_inline(
            "Left out of the statistics across rows:" if context.get("stats") else
            "No statistics across rows: no row has every method's runs finished:"), small)]
        story += [Paragraph(_inline(f"- {line}"), small) for line in context["stats_left_out"]]
    return story


def _story_start(title: str, description: str, provenance: list[tuple[str, str]],
                 styles, small) -> list:
    """The title, the description and the provenance table every report opens with."""
    return [Paragraph(_inline(title), styles["Title"]),
            Paragraph(_inline(description), styles["BodyText"]), Spacer(1, 6),
            Table([[Paragraph(_inline(k), small), Paragraph(_inline(v), small)]
                   for k, v in provenance], colWidths=[3 * cm, 22 * cm]),
            Spacer(1, 6)]


def _build(path: Path, title: str, story: list) -> None:
    buffer = io.BytesIO()  # written atomically once whole (spot.runs)
    document = SimpleDocTemplate(buffer, pagesize=landscape(A4), leftMargin=1.2 * cm,
                                 rightMargin=1.2 * cm, topMargin=1.2 * cm, bottomMargin=1.2 * cm,
                                 title=title, author="spot report", creator="spot",
                                 producer="spot", invariant=1)
    document.build(story)
    atomic_write_bytes(path, buffer.getvalue())


def write_pdf(path: Path, context: dict, table: pd.DataFrame,
              figures: list[tuple[Path, str]], late: pd.DataFrame | None = None) -> None:
    """The PDF of a training spec's report (report.md.j2's sections)."""
    styles = getSampleStyleSheet()
    small = styles["BodyText"].clone("small", fontSize=7, leading=8.5)
    profile = context["profile"]
    provenance = [
        ("profile", f"{profile.name}: {profile.description}"),
        ("seeds", context["seeds"]),
        ("gradient steps", profile.schedule()),
        *([("behaviour-model steps", context["behavior_steps"])]
          if context.get("behavior_steps") else []),
        ("data source", context["data_sources"]), ("evaluated on", context["environments"]),
        ("runs", context["counts"]),
        ("machine", context["machines"]), ("commit", context["commits"]),
        ("runs finished", context["finished"]),
    ]
    story = _story_start(context["title"], context["description"], provenance, styles, small)
    story += [Paragraph(_inline(context["cell_note"] + " " + context["data_note"]), small),
              Spacer(1, 6)]
    story += [_grid(table, small), Spacer(1, 8)]
    if late is not None and len(late):
        story += [Paragraph(_inline(context["late_note"]), small), Spacer(1, 4),
                  _grid(late, small), Spacer(1, 8)]
    if context.get("support_note"):
        story += [Paragraph("Measured constraint strength", styles["Heading3"]),
                  Paragraph(_inline(context["support_note"]), small), Spacer(1, 4),
                  _grid(context["support_frame"], small), Spacer(1, 8)]
    for figure, caption in figures:
        story += _figure(figure, caption, small)
    story += _across_rows(context, styles, small)
    if context["findings"]:
        story += [Spacer(1, 6), Paragraph("What was checked and found", styles["Heading3"])]
        story += [Paragraph(_inline(f"• {line}"), small) for line in context["findings"]]
    if context["problems"]:
        story += [Spacer(1, 6), Paragraph("Runs that did not finish", styles["Heading3"])]
        story += [Paragraph(_inline(line), small) for line in context["problems"]]
    if context["other_data"]:
        story += [Spacer(1, 6), Paragraph("Runs on another file of their dataset",
                                          styles["Heading3"])]
        story += [Paragraph(_inline(line), small) for line in context["other_data"]]
    story += [Spacer(1, 6), Paragraph(_inline(
        f"Built by `{context['command']}` from the run directories"
        + (f" and `reproductions/{context['paper_file']}`" if context["paper_file"] else "")
        + "."), small)]
    _build(path, context["title"], story)


def write_blocks_pdf(path: Path, title: str, description: str,
                     provenance: list[tuple[str, str]], blocks: list) -> None:
    """A report made of blocks in order: a paragraph (str), a table (DataFrame), a figure
    ((path, caption))."""
    styles = getSampleStyleSheet()
    small = styles["BodyText"].clone("small", fontSize=7, leading=8.5)
    story = _story_start(title, description, provenance, styles, small)
    for block in blocks:
        if isinstance(block, pd.DataFrame):
            story += [_grid(block, small), Spacer(1, 8)]
        elif isinstance(block, tuple):
            story += _figure(*block, small)
        else:
            story += [Paragraph(_inline(block), small), Spacer(1, 4)]
    _build(path, title, story)
