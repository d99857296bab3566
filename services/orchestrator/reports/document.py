"""A report as data (sections of text, tables, figures and code), written as self-contained HTML and as markdown.

Both outputs come from the same `Report`, so they never disagree. Everything in a report may be
untrusted text (LLM transcripts, reward code): the HTML template escapes it (jinja2 autoescape),
and the markdown writer escapes table cells and inline text and fences code with a fence longer
than any backtick run inside it.
"""

from __future__ import annotations

import base64
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import jinja2

TEMPLATES = Path(__file__).resolve().parent / "templates"


@dataclass
class Text:
    text: str
    kind: str = "text"


@dataclass
class Note:
    text: str
    kind: str = "note"


@dataclass
class Heading:
    text: str
    kind: str = "heading"


@dataclass
class Items:
    """A bullet list of (label, text) pairs; an empty label gives a plain item."""

    items: list[tuple[str, str]]
    kind: str = "items"


@dataclass
class Figure:
    name: str  # file stem: figures/<name>.png
    png: bytes
    caption: str
    alt: str = ""
    kind: str = "figure"

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", self.name):
            raise ValueError(f"figure name {self.name!r} must be letters, digits, '-' and '_' (a file stem)")
        if not self.png.startswith(b"\x89PNG\r\n\x1a\n"):
            raise ValueError(f"figure {self.name!r} is not a PNG")

    @property
    def size(self) -> tuple[int, int]:
        from PIL import Image

        with Image.open(io.BytesIO(self.png)) as image:
            return image.size

    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]


@dataclass
class Video:
    """A trained candidate's evaluation episode: an H.264 mp4 and its looping WebP thumbnail (markdown shows the
    thumbnail, linked to the mp4; HTML embeds the mp4, looping and muted, with the WebP as fallback)."""

    name: str  # file stem: videos/<name>.mp4 and videos/<name>.webp
    mp4: bytes
    webp: bytes
    caption: str
    width: int
    height: int
    kind: str = "video"

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", self.name):
            raise ValueError(f"video name {self.name!r} must be letters, digits, '-' and '_' (a file stem)")
        if self.mp4[4:8] != b"ftyp":
            raise ValueError(f"video {self.name!r} is not an mp4 (no ftyp box)")
        if not (self.webp[:4] == b"RIFF" and self.webp[8:12] == b"WEBP"):
            raise ValueError(f"video {self.name!r}: the thumbnail is not a WebP")


@dataclass
class Table:
    columns: list[str]
    rows: list[list[str]]
    caption: str = ""
    numeric: list[bool] = field(default_factory=list)  # right-aligned columns
    kind: str = "table"

    def __post_init__(self) -> None:
        for i, row in enumerate(self.rows):
            if len(row) != len(self.columns):
                raise ValueError(f"table row {i} has {len(row)} cells, the table has {len(self.columns)} columns")
        self.numeric = (list(self.numeric) + [False] * len(self.columns))[:len(self.columns)]


@dataclass
class Code:
    text: str
    language: str = "python"
    caption: str = ""
    kind: str = "code"


Block = Text | Note | Heading | Items | Figure | Video | Table | Code


@dataclass
class Section:
    title: str
    blocks: list[Block] = field(default_factory=list)

    @property
    def anchor(self) -> str:
        return re.sub(r"[^a-z0-9]+", "-", self.title.lower()).strip("-") or "section"


@dataclass
class Report:
    title: str
    subtitle: str = ""
    meta: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    sections: list[Section] = field(default_factory=list)
    footer: str = ""  # closing text of every page (what the scores mean)

    def figures(self) -> list[Figure]:
        return [b for s in self.sections for b in s.blocks if isinstance(b, Figure)]

    def videos(self) -> list[Video]:
        return [b for s in self.sections for b in s.blocks if isinstance(b, Video)]

    def validate(self) -> None:
        for what, names in (("figure", [f.name for f in self.figures()]), ("video", [v.name for v in self.videos()])):
            duplicates = sorted({n for n in names if names.count(n) > 1})
            if duplicates:
                raise ValueError(f"{what} names must be unique in a report; repeated: {', '.join(duplicates)}")


# ---- HTML ----------------------------------------------------------------------------------------
def _environment() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True,
                              undefined=jinja2.StrictUndefined, trim_blocks=False, lstrip_blocks=False)


def render_html(report: Report) -> str:
    """One self-contained page: CSS inline, every figure a data: URI, nothing fetched from anywhere."""
    report.validate()
    uris = {f.name: "data:image/png;base64," + base64.b64encode(f.png).decode("ascii") for f in report.figures()}
    for v in report.videos():
        uris[f"video:{v.name}"] = "data:video/mp4;base64," + base64.b64encode(v.mp4).decode("ascii")
        uris[f"thumb:{v.name}"] = "data:image/webp;base64," + base64.b64encode(v.webp).decode("ascii")
    return _environment().get_template("report.html.j2").render(report=report, data_uris=uris)


# ---- markdown ------------------------------------------------------------------------------------
_MD_SPECIAL = re.compile(r"([\\`*_\[\]|#])")


def md_text(text: str) -> str:
    """Inline markdown that shows `text` literally: HTML neutralised, markup characters escaped, one line."""
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    text = _MD_SPECIAL.sub(r"\\\1", text)
    return re.sub(r"\s*\n\s*", " ", text).strip()


def md_fence(text: str, language: str = "") -> str:
    longest = max((len(run) for run in re.findall(r"`+", text)), default=0)
    fence = "`" * max(3, longest + 1)
    return f"{fence}{language}\n{text.rstrip()}\n{fence}"


def render_markdown(report: Report, figure_dir: str = "figures") -> str:
    report.validate()
    out = [f"# {md_text(report.title)}", ""]
    if report.subtitle:
        out += [md_text(report.subtitle), ""]
    if report.meta:
        out += ["| | |", "| --- | --- |"] + [f"| **{md_text(k)}** | {md_text(v)} |" for k, v in report.meta] + [""]
    for note in report.notes:
        out += [f"> {md_text(note)}", ""]
    for section in report.sections:
        out += [f"## {md_text(section.title)}", ""]
        for block in section.blocks:
            out += _md_block(block, figure_dir) + [""]
    if report.footer:
        out += ["---", "", md_text(report.footer), ""]
    return "\n".join(out).rstrip() + "\n"


def _md_block(block: Block, figure_dir: str) -> list[str]:
    if isinstance(block, Text):
        return [md_text(block.text)]
    if isinstance(block, Note):
        return [f"> {md_text(block.text)}"]
    if isinstance(block, Heading):
        return [f"### {md_text(block.text)}"]
    if isinstance(block, Items):
        return [f"- **{md_text(label)}:** {md_text(text)}" if label else f"- {md_text(text)}"
                for label, text in block.items]
    if isinstance(block, Figure):
        alt = md_text(block.alt or block.caption)
        return [f"![{alt}]({figure_dir}/{block.name}.png)", "", f"*{md_text(block.caption)}*"]
    if isinstance(block, Video):
        alt = md_text(block.caption)
        return [f"[![{alt}](videos/{block.name}.webp)](videos/{block.name}.mp4)", "",
                f"*{md_text(block.caption)}* (click for the mp4)"]
    if isinstance(block, Table):
        align = ["---:" if n else "---" for n in block.numeric]
        lines = ["| " + " | ".join(md_text(c) for c in block.columns) + " |", "| " + " | ".join(align) + " |"]
        lines += ["| " + " | ".join(md_text(c) for c in row) + " |" for row in block.rows]
        if block.caption:
            lines += ["", f"*{md_text(block.caption)}*"]
        return lines
    if isinstance(block, Code):
        return ([md_text(block.caption), ""] if block.caption else []) + [md_fence(block.text, block.language)]
    raise TypeError(f"unknown report block {type(block).__name__}")


def write_report(report: Report, out_dir: str | Path) -> dict[str, Path]:
    """report.html, report.md, figures/<name>.png and videos/<name>.{mp4,webp} in `out_dir`; returns the paths
    written."""
    out = Path(out_dir)
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for figure in report.figures():
        path = figures / f"{figure.name}.png"
        _atomic_write(path, figure.png)
        paths[f"figure:{figure.name}"] = path
    if report.videos():
        videos = out / "videos"
        videos.mkdir(parents=True, exist_ok=True)
        for v in report.videos():
            paths[f"video:{v.name}"] = _atomic_write(videos / f"{v.name}.mp4", v.mp4)
            paths[f"thumbnail:{v.name}"] = _atomic_write(videos / f"{v.name}.webp", v.webp)
    paths["html"] = _atomic_write(out / "report.html", render_html(report).encode())
    paths["markdown"] = _atomic_write(out / "report.md", render_markdown(report).encode())
    return paths


def _atomic_write(path: Path, data: bytes) -> Path:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path
