"""``motionwords tag ... --html REPORT.html``: the tag timeline as one self-contained HTML page.

One row per recording on a shared time axis (seconds, scaled to the longest recording), one
coloured span per tag, a colour per label with a legend; hovering a span shows its label,
clip, times and peak score (SVG ``<title>``, so the file needs no script, no stylesheet and no
network: it opens anywhere, mails as one attachment). Recordings with no tag keep their
(empty) row, so an editor sees what was found nothing in too. Pure text building; the tagger
(``clients/tagger.py``) calls :func:`write_html`.
"""

from __future__ import annotations

import html
import os
from collections.abc import Sequence
from pathlib import Path

__all__ = ["PALETTE", "label_colours", "render_html", "recording_durations", "write_html"]

#: Tableau 10, then a few more: distinct on white, colour-blind friendly in its first half.
PALETTE = ("#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
           "#9c755f", "#bab0ac", "#1f77b4", "#17becf", "#bcbd22", "#8c564b", "#e377c2", "#7f7f7f")
UNLABELLED = "(no label)"
_NAME_W, _PLOT_W, _ROW_H, _AXIS_H = 260, 900, 22, 26


def label_colours(labels: Sequence[str]) -> dict[str, str]:
    """A colour per distinct label, in sorted label order (the same labels give the same colours).

    >>> label_colours(["walk", "jump", "walk"])
    {'jump': '#4e79a7', 'walk': '#f28e2b'}
    """
    return {label: PALETTE[i % len(PALETTE)] for i, label in enumerate(sorted(set(labels)))}


def _tick_step(duration_s: float) -> float:
    for step in (0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 1800, 3600):
        if duration_s / step <= 12:
            return float(step)
    return 7200.0


def render_html(tags: Sequence, recordings: Sequence[tuple[str, float]], *, title: str = "motionwords tags") -> str:
    """The page as text.

    Parameters
    ----------
    tags : sequence of Tag
        ``recording, start_s, end_s, label, clip, peak_score`` (``clients.tagger.Tag``).
    recordings : sequence of (name, duration_s)
        Every recording tagged, in row order (those without tags too).
    title : str
    """
    names = [name for name, _ in recordings]
    for t in tags:  # a tag of a recording not listed still gets its row
        if t.recording not in names:
            names.append(t.recording)
    durations = dict(recordings)
    longest = max([d for d in durations.values() if d > 0] + [t.end_s for t in tags] + [1.0])
    colours = label_colours([t.label or UNLABELLED for t in tags])
    scale = _PLOT_W / longest
    height = _AXIS_H + _ROW_H * len(names) + 8
    width = _NAME_W + _PLOT_W + 20
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'viewBox="0 0 {width} {height}" font-family="system-ui, sans-serif" font-size="12">']
    step = _tick_step(longest)
    k = 0
    while k * step <= longest + 1e-9:
        x = _NAME_W + k * step * scale
        svg.append(f'<line x1="{x:.1f}" y1="{_AXIS_H - 6}" x2="{x:.1f}" y2="{height - 8}" stroke="#e3e3e3"/>')
        svg.append(f'<text x="{x:.1f}" y="{_AXIS_H - 10}" text-anchor="middle" fill="#666">{k * step:g} s</text>')
        k += 1
    by_recording: dict[str, list] = {}
    for t in tags:
        by_recording.setdefault(t.recording, []).append(t)
    for row, name in enumerate(names):
        y = _AXIS_H + row * _ROW_H
        short = Path(name).name
        svg.append(f'<text x="{_NAME_W - 8}" y="{y + _ROW_H * 0.68:.1f}" text-anchor="end" fill="#222">'
                   f'<title>{html.escape(name)}</title>{html.escape(short[:40])}</text>')
        d = durations.get(name)
        if d:
            svg.append(f'<rect x="{_NAME_W}" y="{y + 4}" width="{d * scale:.1f}" height="{_ROW_H - 8}" '
                       'fill="#f3f3f3"/>')
        for t in by_recording.get(name, []):
            label = t.label or UNLABELLED
            x0, w = _NAME_W + t.start_s * scale, max((t.end_s - t.start_s) * scale, 2.0)
            tip = (f"{label} ({t.clip}): {t.start_s:.2f}-{t.end_s:.2f} s, "
                   f"{t.end_s - t.start_s:.2f} s, peak score {t.peak_score:.3f}")
            svg.append(f'<rect x="{x0:.1f}" y="{y + 2}" width="{w:.1f}" height="{_ROW_H - 4}" rx="3" '
                       f'fill="{colours[label]}" data-label="{html.escape(label)}">'
                       f'<title>{html.escape(tip)}</title></rect>')
            if w > 8 * len(label) + 8:  # the label inside the span when it fits
                svg.append(f'<text x="{x0 + 4:.1f}" y="{y + _ROW_H * 0.68:.1f}" fill="#fff" pointer-events="none">'
                           f'{html.escape(label)}</text>')
    svg.append("</svg>")
    legend = "".join(f'<span class="key"><i style="background:{c}"></i>{html.escape(label)} '
                     f'({sum(1 for t in tags if (t.label or UNLABELLED) == label)})</span>'
                     for label, c in colours.items())
    return "\n".join([
        "<!doctype html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>",
        "<style>body{font:14px system-ui,sans-serif;margin:16px;color:#222}"
        ".key{margin-right:14px;white-space:nowrap}.key i{display:inline-block;width:12px;height:12px;"
        "border-radius:2px;margin-right:4px;vertical-align:-1px}svg rect[data-label]:hover{stroke:#000}</style>",
        "</head><body>",
        f"<h1 style=\"font-size:18px\">{html.escape(title)}</h1>",
        f"<p>{len(names)} recording(s), {len(tags)} occurrence(s). Hover a span for its clip, times and "
        "peak score.</p>",
        f"<p>{legend or 'No occurrence found.'}</p>",
        "\n".join(svg),
        "</body></html>", ""])


def recording_durations(recordings: Sequence[str | os.PathLike[str]]) -> list[tuple[str, float]]:
    """``(name, duration_s)`` of every BVH file the tagger finds in ``recordings``, in its order.

    Reads only each file's header up to ``Frame Time`` (frames x frame time); a file whose
    header does not say gets duration 0 (its row is then as long as its last tag).
    """
    from motionwords.protocol.bvh import scan_bvh_paths

    files, _ = scan_bvh_paths(recordings)
    return [(str(f), _header_duration(f)) for f in files]


def _header_duration(path: Path) -> float:
    n_frames = frame_time = None
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            for _, line in zip(range(100_000), fh):
                key, _, value = line.strip().partition(":")
                if key.lower() == "frames":
                    n_frames = int(value)
                elif key.lower() == "frame time":
                    frame_time = float(value)
                    break
    except (OSError, ValueError):
        return 0.0
    return n_frames * frame_time if n_frames and frame_time and frame_time > 0 else 0.0


def write_html(path: str | os.PathLike[str], tags: Sequence, recordings: Sequence[tuple[str, float]], *,
               title: str = "motionwords tags") -> Path:
    """Write :func:`render_html` to ``path`` atomically (temporary file, then ``os.replace``)."""
    target = Path(path)
    tmp = target.with_name(f".{target.name}.tmp{os.getpid()}")
    tmp.write_text(render_html(tags, recordings, title=title), encoding="utf-8")
    os.replace(tmp, target)
    return target
