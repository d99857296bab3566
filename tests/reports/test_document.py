"""The report writer: self-contained HTML, escaped untrusted text, markdown whose figure links exist."""

from __future__ import annotations

import base64
import re
from html.parser import HTMLParser

import pytest
from report_fakes import UNSAFE_REWARD

from services.orchestrator.reports import figures as f
from services.orchestrator.reports.document import (
    Code,
    Figure,
    Items,
    Report,
    Section,
    Table,
    Text,
    md_fence,
    md_text,
    render_html,
    render_markdown,
    write_report,
)

PNG = f.training_curve_figure({"c": [(0, 1.0), (10, 2.0)]})
HOSTILE = '</script><script>alert("x")</script> <img src="https://evil.example/x.png"> | *bold* `tick`'


class Tags(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def _report() -> Report:
    return Report(title="T <b>", subtitle=HOSTILE, meta=[("Run id", "run-1"), ("Note", HOSTILE)], notes=[HOSTILE],
                  sections=[Section("Figures & code", [Figure("curve", PNG, "a caption " + HOSTILE),
                                                       Code(UNSAFE_REWARD, caption=HOSTILE), Text(HOSTILE),
                                                       Items([("speed", HOSTILE), ("", "plain")])]),
                            Section("Tables", [Table(["A", "B | C"], [["1", HOSTILE]], caption=HOSTILE,
                                                     numeric=[True])])])


def test_html_is_self_contained_every_image_a_data_uri_of_its_figure():
    html = render_html(_report())
    parser = Tags()
    parser.feed(html)
    images = [attrs for tag, attrs in parser.tags if tag == "img"]
    assert len(images) == 1
    src = images[0]["src"]
    assert src.startswith("data:image/png;base64,")
    assert base64.b64decode(src.split(",", 1)[1]) == PNG
    assert (images[0]["width"], images[0]["height"]) == tuple(map(str, f.size_px("wide")))
    for tag, attrs in parser.tags:
        for name in ("src", "href"):
            value = attrs.get(name) or ""
            assert not re.match(r"(?i)\s*(https?:)?//", value), f"<{tag} {name}={value!r}> leaves the page"
    assert not [t for t, _ in parser.tags if t in ("script", "link", "iframe", "object")]
    assert "<style>" in html  # the CSS is inline


def test_untrusted_text_is_escaped_in_html():
    html = render_html(_report())
    assert "<script" not in html.lower()
    assert "&lt;/script&gt;&lt;script&gt;" in html
    assert "&lt;img src=&#34;https://evil.example/x.png&#34;&gt;" in html
    # Reward code stays readable inside <pre><code>, escaped.
    assert "&lt;b&gt;bold&lt;/b&gt;" in html and 'forward = metrics[&#34;forward_reward&#34;]' in html


def test_markdown_escapes_text_and_fences_code_longer_than_its_backticks(tmp_path):
    md = render_markdown(_report())
    # Inside a fenced block text is literal (never HTML); everywhere else it must be neutralised.
    outside = re.sub(r"(?ms)^```python\n.*?^```$", "", md)
    assert "<script" not in outside.lower() and "&lt;/script&gt;&lt;script&gt;" in outside
    assert "| A | B \\| C |" in md and "| ---: | --- |" in md  # the header's | is escaped, numeric column right
    assert "\\*bold\\* \\`tick\\`" in md
    assert "```python\n" + UNSAFE_REWARD.rstrip() + "\n```" in md
    assert md_fence("x = '```'\n", "python") == "````python\nx = '```'\n````"
    assert md_text("a\n  b|c") == "a b\\|c"


def test_write_report_writes_html_markdown_and_the_figures_the_markdown_links(tmp_path):
    paths = write_report(_report(), tmp_path / "out")
    out = tmp_path / "out"
    assert paths["html"] == out / "report.html" and paths["markdown"] == out / "report.md"
    md = (out / "report.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert links == ["figures/curve.png"]
    assert all((out / link).read_bytes() == PNG for link in links)
    assert paths["figure:curve"] == out / "figures" / "curve.png"
    assert not list(out.rglob(".*.tmp"))


def test_blocks_refuse_malformed_content():
    with pytest.raises(ValueError, match="row 0 has 1 cells, the table has 2 columns"):
        Table(["a", "b"], [["1"]])
    with pytest.raises(ValueError, match="must be letters, digits"):
        Figure("../escape", PNG, "x")
    with pytest.raises(ValueError, match="is not a PNG"):
        Figure("x", b"GIF89a", "x")
    report = Report(title="t", sections=[Section("a", [Figure("x", PNG, "1")]), Section("b", [Figure("x", PNG, "2")])])
    with pytest.raises(ValueError, match="repeated: x"):
        render_html(report)
