"""The block diagram as a picture: Drake's Graphviz text
(``Diagram.GetGraphvizString``) rendered to SVG by Graphviz's ``dot`` when it
is installed (Debian: ``apt-get install graphviz``). Without ``dot`` the text
form is all there is, and these functions say so by returning None."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

DOT_TIMEOUT_S = 120.0


class GraphvizError(RuntimeError):
    pass


def find_dot() -> str | None:
    """Path of Graphviz's ``dot``, or None."""
    return shutil.which("dot")


def render_svg(dot_text: str) -> str | None:
    """SVG text of a Graphviz graph, or None when ``dot`` is not installed.
    A graph that ``dot`` rejects raises GraphvizError with its message."""
    dot = find_dot()
    if dot is None:
        return None
    try:
        done = subprocess.run([dot, "-Tsvg"], input=dot_text.encode(), capture_output=True,
                              timeout=DOT_TIMEOUT_S)
    except subprocess.TimeoutExpired as e:
        raise GraphvizError(f"dot took longer than {DOT_TIMEOUT_S:g} s") from e
    if done.returncode != 0:
        raise GraphvizError(f"dot failed ({done.returncode}): "
                            + done.stderr.decode(errors="replace").strip())
    return done.stdout.decode()


def write_diagram_svg(dot_path: Path, svg_path: Path | None = None,
                      strict: bool = False) -> Path | None:
    """Render ``dot_path`` (Graphviz text, kept) next to it as ``.svg``;
    returns the SVG's path, or None when ``dot`` is not installed. If ``dot``
    fails, raise GraphvizError when ``strict``, else say so on stderr and
    return None (a run folder is not lost for want of a picture)."""
    dot_path = Path(dot_path)
    try:
        svg = render_svg(dot_path.read_text())
    except GraphvizError as e:
        if strict:
            raise
        print(f"rcm-drake: warning: no {dot_path.with_suffix('.svg').name}: {e}",
              file=sys.stderr)
        return None
    if svg is None:
        return None
    svg_path = Path(svg_path) if svg_path else dot_path.with_suffix(".svg")
    svg_path.write_text(svg)
    return svg_path


def diagram_svg(diagram, max_depth: int = 1) -> str | None:
    """SVG of a Drake Diagram (for a notebook: ``IPython.display.SVG(...)``),
    or None when ``dot`` is not installed."""
    return render_svg(diagram.GetGraphvizString(max_depth=max_depth))
