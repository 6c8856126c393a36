"""``tag --html``: the self-contained tag timeline page (clients/tag_report.py)."""

from __future__ import annotations

import re
from html.parser import HTMLParser

from motionwords.clients.tag_report import label_colours, recording_durations, render_html, write_html
from motionwords.clients.tagger import Tag


class _Spans(HTMLParser):
    """Collects the tag rectangles (data-label) and their hover titles."""

    def __init__(self) -> None:
        super().__init__()
        self.spans: list[dict] = []
        self.in_span_title = False
        self.external: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "rect" and "data-label" in a:
            self.spans.append(dict(a, title=""))
        self.in_span_title = tag == "title" and bool(self.spans) and self.spans[-1]["title"] == ""
        for key in ("src", "href"):
            if key in a:
                self.external.append(a[key])

    def handle_data(self, data):
        if self.in_span_title:
            self.spans[-1]["title"] += data

    def handle_endtag(self, tag):
        if tag == "title":
            self.in_span_title = False


TAGS = [Tag("a.bvh", 1.0, 3.0, "walk", "walk_1", 0.81), Tag("a.bvh", 4.0, 5.0, "jump", "jump_0", 0.66),
        Tag("b.bvh", 0.5, 2.0, "walk", "walk_2", 0.7), Tag("b.bvh", 2.5, 3.0, None, "clip9", 0.6)]


def test_one_span_per_tag_coloured_by_label_with_scores_on_hover():
    text = render_html(TAGS, [("a.bvh", 10.0), ("b.bvh", 5.0), ("c.bvh", 2.0)])
    parser = _Spans()
    parser.feed(text)
    assert [s["data-label"] for s in parser.spans] == ["walk", "jump", "walk", "(no label)"]
    colours = label_colours(["walk", "jump", "(no label)"])
    assert [s["fill"] for s in parser.spans] == [colours[s["data-label"]] for s in parser.spans]
    assert len(set(colours.values())) == 3
    assert parser.spans[0]["title"] == "walk (walk_1): 1.00-3.00 s, 2.00 s, peak score 0.810"
    # Spans sit on one time axis: x grows with start_s, width with the duration.
    xs = [float(s["x"]) for s in parser.spans[:2]]
    ws = [float(s["width"]) for s in parser.spans[:2]]
    assert xs[0] < xs[1] and abs(ws[0] - 2 * ws[1]) < 0.2
    # One row per recording, the untagged one too; nothing loaded from outside.
    assert all(name in text for name in ("a.bvh", "b.bvh", "c.bvh"))
    assert parser.external == [] and "<script" not in text


def test_names_and_labels_are_escaped():
    text = render_html([Tag("<x>.bvh", 0.0, 1.0, "<b>", "c&d", 0.5)], [("<x>.bvh", 2.0)])
    assert 'data-label="&lt;b&gt;"' in text and "&lt;x&gt;.bvh" in text and "c&amp;d" in text
    assert "<x>" not in text and "<b>" not in text


def test_write_html_and_durations_from_bvh_headers(tmp_path):
    bvh = tmp_path / "rec.bvh"
    bvh.write_text("HIERARCHY\nROOT Hips\n{\n}\nMOTION\nFrames: 90\nFrame Time: 0.0333333\n0 0 0\n")
    (name, duration), = recording_durations([tmp_path])
    assert name == str(bvh) and abs(duration - 3.0) < 1e-3
    out = write_html(tmp_path / "report.html", [Tag(str(bvh), 0.2, 1.5, "walk", "walk_1", 0.9)], [(name, duration)])
    text = out.read_text(encoding="utf-8")
    assert text.startswith("<!doctype html>") and re.search(r'data-label="walk"', text)
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was moved into place
