"""``rcm-drake screenshot``: a PNG of a replay or report page with headless Chromium
(rcm_drake.outputs.browser)."""
import argparse
import re
import sys
from pathlib import Path

from rcm_drake.outputs.browser import find_chromium, screenshot

__all__ = ["SCREENSHOT_HELP", "add_parsers", "screenshot_command"]

SCREENSHOT_HELP = """\
Screenshot one of the project's pages with headless Chromium (Debian's
`chromium`), offline: a run's replay.html at a replay time (--time), or a run
or sweep report (index.html) once its images have loaded. Prints the load
time, the PNG's size and any console error (exit status 1 if there is one).

  rcm-drake screenshot out/breathing_iiwa/replay.html --time 5 --out replay.png
  rcm-drake screenshot out/breathing_iiwa/index.html --out report.png --scale 0.5
"""


def _size(text: str):
    m = re.fullmatch(r"(\d+)x(\d+)", text)
    if not m or not (100 <= int(m.group(1)) <= 4000 and 100 <= int(m.group(2)) <= 4000):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not allowed; allowed: WIDTHxHEIGHT, 100 to 4000 pixels each")
    return int(m.group(1)), int(m.group(2))


def _scale(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not 0.1 <= x <= 2.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed; allowed: 0.1 to 2")
    return x


def screenshot_command(args) -> int:
    """0 for a clean page; 1 if it logged an error or requested a remote URL; 2 for
    a missing page or no chromium."""
    page = Path(args.page)
    if not page.is_file():
        print(f"rcm-drake: error: page = {str(page)!r}: no such file; allowed: an existing "
              "replay.html or index.html", file=sys.stderr)
        return 2
    if find_chromium() is None:
        print("rcm-drake: error: chromium not found; install Debian's chromium "
              "(apt-get install -y chromium) or set RCM_DRAKE_CHROMIUM", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    m = screenshot(page, out, size=args.size, t=args.time, full_page=args.full_page,
                   scale=args.scale)
    print(f"rcm-drake: {out}: {m['bytes'] / 1024:.0f} kB; page loaded in {m['load_s']:.2f} s, "
          f"ready {m['ready_s']:.2f} s later")
    for e in m["errors"] + [f"remote request: {u}" for u in m["remote_requests"]]:
        print(f"rcm-drake: page error: {e}", file=sys.stderr)
    return 1 if m["errors"] or m["remote_requests"] else 0


def add_parsers(sub) -> None:
    """Register screenshot on the command's subparsers."""
    p = sub.add_parser("screenshot", help="PNG of a replay or report page (headless Chromium)",
                       description=SCREENSHOT_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("page", help="replay.html or index.html")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--time", type=float, default=None, metavar="T",
                   help="replay time in seconds (replay pages; default: the first frame)")
    p.add_argument("--size", type=_size, default=(1000, 640), metavar="WxH",
                   help="viewport in CSS pixels (default 1000x640)")
    p.add_argument("--full-page", action="store_true", help="the whole page, not the viewport")
    p.add_argument("--scale", type=_scale, default=1.0, help="scale the PNG (0.1 to 2)")
    p.set_defaults(fn=screenshot_command)
