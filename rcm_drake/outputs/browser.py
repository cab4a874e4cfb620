"""Headless Chromium, driven over the DevTools protocol on a pipe (no socket,
no downloaded browser, Python standard library only): open the project's own
``file://`` pages, collect console messages, errors and requests, run a
script, take screenshots.

Used by ``rcm-drake screenshot`` (rcm_drake.cli.screenshot; the README's
pictures) and the browser tests. The browser is Debian's ``chromium``
(``apt-get install chromium``); set ``RCM_DRAKE_CHROMIUM`` to use another binary.
Every launch gets a fresh profile in a temporary folder, and host-name resolution
is switched off, so a page cannot reach the network even if it tried (the tests
also check that every request is ``file:``, ``data:`` or ``blob:``).

WebGL (Meshcat) runs on SwiftShader, Chromium's CPU renderer:
``--use-angle=swiftshader --enable-unsafe-swiftshader``.
"""
from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

CANDIDATES = ("chromium", "chromium-browser")

FLAGS = (
    "--headless",
    "--no-sandbox",  # CI runs as root
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--mute-audio",
    "--host-resolver-rules=MAP * ~NOTFOUND",
    "--hide-scrollbars",
)


def find_chromium() -> str | None:
    """Path of the Chromium binary, or None."""
    env = os.environ.get("RCM_DRAKE_CHROMIUM")
    if env:
        return env if Path(env).exists() or shutil.which(env) else None
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


#: Child side: move the two pipe ends to fds 3 and 4, then become chromium.
_FD_WRAPPER = """\
import fcntl, os, sys
r, w = (fcntl.fcntl(int(fd), fcntl.F_DUPFD, 10) for fd in sys.argv[1:3])
os.dup2(r, 3)
os.dup2(w, 4)
os.execv(sys.argv[3], sys.argv[3:])
"""


class BrowserError(RuntimeError):
    pass


@dataclass
class PageLog:
    """What a page did: console messages (level, text), uncaught exceptions,
    browser log entries (level, text, url) and requested URLs."""

    console: list = field(default_factory=list)
    exceptions: list = field(default_factory=list)
    log: list = field(default_factory=list)
    requests: list = field(default_factory=list)

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and error-level log entries."""
        out = [f"console.{lvl}: {text}" for lvl, text in self.console
               if lvl in ("error", "assert")]
        out += [f"exception: {text}" for text in self.exceptions]
        out += [f"log {lvl}: {text} ({url})" for lvl, text, url in self.log if lvl == "error"]
        return out

    def remote_requests(self) -> list[str]:
        """Requested URLs that are not file:, data: or blob:."""
        return [u for u in self.requests
                if not u.startswith(("file:", "data:", "blob:", "about:"))]


class Browser:
    """One headless Chromium process with one page (tab).

    >>> with Browser() as b:
    ...     b.open("file:///tmp/x.html", size=(800, 600))
    ...     b.wait_for("document.readyState == 'complete'")
    ...     b.screenshot("/tmp/x.png")
    """

    def __init__(self, binary: str | None = None, timeout_s: float = 60.0):
        self.binary = binary or find_chromium()
        if not self.binary:
            raise BrowserError("chromium not found (Debian: apt-get install -y chromium)")
        self.timeout_s = timeout_s
        self._next_id = 0
        self._buffer = b""
        self._events: list = []
        self.session = None
        self.log = PageLog()
        self.proc = None

    # --- process and pipe ----------------------------------------------------
    def __enter__(self):
        self.profile = tempfile.mkdtemp(prefix="rcm-drake-chromium-")
        self._stderr = open(Path(self.profile) / "stderr.txt", "wb")
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # --remote-debugging-pipe: the browser reads commands on fd 3 and
        # writes answers on fd 4. A small Python exec wrapper puts our pipe
        # ends there (a shell cannot name fds above 9; preexec_fn is unsafe
        # with threads, and Meshcat's server runs some).
        args = [*FLAGS, f"--user-data-dir={self.profile}", "--remote-debugging-pipe",
                "about:blank"]
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _FD_WRAPPER, str(to_browser_r), str(from_browser_w),
             self.binary, *args],
            pass_fds=(to_browser_r, from_browser_w), stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=self._stderr, start_new_session=True)
        os.close(to_browser_r)
        os.close(from_browser_w)
        try:
            self.call("Browser.getVersion")
        except Exception:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc):
        if self.proc is not None:
            try:
                if self.proc.poll() is None:
                    self._send("Browser.close", {})
                self.proc.wait(timeout=10)
            except Exception:
                self.proc.kill()  # the one process we started, by its handle
                self.proc.wait(timeout=10)
            finally:
                self._stderr.close()
        for fd in (self._to_browser, self._from_browser):
            try:
                os.close(fd)
            except OSError:
                pass
        shutil.rmtree(getattr(self, "profile", ""), ignore_errors=True)
        self.proc = None

    def stderr_tail(self, lines: int = 8) -> str:
        """The end of chromium's own log, for error messages."""
        try:
            text = (Path(self.profile) / "stderr.txt").read_text(errors="replace")
        except OSError:
            return ""
        keep = [ln for ln in text.splitlines() if "dbus" not in ln and ln.strip()]
        return "\n".join(keep[-lines:])

    def _send(self, method, params, session=None) -> int:
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        return self._next_id

    def _read_message(self, deadline):
        while b"\0" not in self._buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BrowserError("timed out waiting for chromium")
            ready, _, _ = select.select([self._from_browser], [], [], remaining)
            if not ready:
                continue
            chunk = os.read(self._from_browser, 1 << 20)
            if not chunk:
                raise BrowserError("chromium closed the pipe (it exited): "
                                   + self.stderr_tail())
            self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(raw)

    def _dispatch(self, message):
        if message.get("sessionId") != self.session:
            return  # the browser's own events, or a closed tab's
        method = message.get("method")
        p = message.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p["args"])
            self.log.console.append((p["type"], text))
        elif method == "Runtime.exceptionThrown":
            d = p["exceptionDetails"]
            self.log.exceptions.append(d.get("exception", {}).get("description", d["text"]))
        elif method == "Log.entryAdded":
            e = p["entry"]
            self.log.log.append((e["level"], e["text"], e.get("url", "")))
        elif method == "Network.requestWillBeSent":
            self.log.requests.append(p["request"]["url"])
        elif method:
            self._events.append(message)

    def call(self, method, params=None, session=None, timeout_s=None):
        """Send a command and return its result (events met meanwhile are recorded)."""
        call_id = self._send(method, params or {}, session)
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            message = self._read_message(deadline)
            if message.get("id") == call_id:
                if "error" in message:
                    raise BrowserError(f"{method}: {message['error']}")
                return message.get("result", {})
            self._dispatch(message)

    def page(self, method, params=None, timeout_s=None):
        return self.call(method, params, session=self.session, timeout_s=timeout_s)

    # --- a page ---------------------------------------------------------------
    def open(self, url: str, size=(1000, 700), timeout_s: float | None = None) -> float:
        """Open ``url`` in a new tab of ``size`` (CSS pixels), closing the
        previous one, and wait for its load event; :attr:`log` starts afresh.
        Returns the seconds it took."""
        t0 = time.monotonic()
        if self.session is not None:
            self.call("Target.closeTarget", {"targetId": self._target})
            self.session = None
        self.log = PageLog()
        self._target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.call("Target.attachToTarget", {
            "targetId": self._target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.page(f"{domain}.enable")
        self.page("Emulation.setDeviceMetricsOverride", {
            "width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False})
        self._events.clear()
        self.page("Page.navigate", {"url": url})
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while not any(e.get("method") == "Page.loadEventFired" for e in self._events):
            self._dispatch(self._read_message(deadline))
        return time.monotonic() - t0

    def evaluate(self, expression: str, await_promise: bool = False):
        result = self.page("Runtime.evaluate", {
            "expression": expression, "returnByValue": True, "awaitPromise": await_promise})
        if "exceptionDetails" in result:
            raise BrowserError(f"{expression!r}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float | None = None,
                 poll_s: float = 0.05) -> float:
        """Poll until ``expression`` is truthy; returns the seconds waited."""
        t0 = time.monotonic()
        deadline = t0 + (timeout_s or self.timeout_s)
        while not self.evaluate(expression):
            if time.monotonic() > deadline:
                raise BrowserError(f"timed out waiting for {expression!r}")
            time.sleep(poll_s)
        return time.monotonic() - t0

    def screenshot(self, path: Path | None = None, scale: float = 1.0,
                   full_page: bool = False) -> bytes:
        """PNG of the viewport (or the whole page), optionally scaled down."""
        params = {"format": "png", "captureBeyondViewport": full_page}
        if full_page or scale != 1.0:
            m = self.page("Page.getLayoutMetrics")["cssContentSize" if full_page
                                                   else "cssVisualViewport"]
            w = m.get("width", m.get("clientWidth"))
            h = m.get("height", m.get("clientHeight"))
            params["clip"] = {"x": 0, "y": 0, "width": w, "height": h, "scale": scale}
        data = base64.b64decode(self.page("Page.captureScreenshot", params)["data"])
        if path is not None:
            Path(path).write_bytes(data)
        return data


def file_url(path) -> str:
    return Path(path).resolve().as_uri()


def replay_url(path, t: float | None = None, **options) -> str:
    """file:// URL of a replay page at time ``t`` with the page's hash options
    (``controls=0``, ``legend=0``)."""
    parts = ([] if t is None else [f"t={t:g}"]) + [f"{k}={v}" for k, v in options.items()]
    return file_url(path) + ("#" + "&".join(parts) if parts else "")


REPLAY_READY = "document.body && document.body.dataset.rcmReady === '1'"
IMAGES_LOADED = ("Array.from(document.images).every(i => i.complete)")


def screenshot(page, out_png, size=(1000, 700), t: float | None = None,
               full_page: bool = False, scale: float = 1.0, **options) -> dict:
    """Screenshot one of the project's pages (``replay.html`` at time ``t``,
    or any other page once its images have loaded) into ``out_png``. Returns
    what was measured: load_s, ready_s, errors, remote_requests, bytes.
    ``options``: the replay page's hash options (controls=0, legend=0)."""
    page = Path(page)
    replay = t is not None or 'id="rcm-data"' in page.read_text(errors="ignore")
    with Browser() as b:
        load_s = b.open(replay_url(page, t, **options) if replay else file_url(page),
                        size=size)
        ready_s = b.wait_for(REPLAY_READY if replay else IMAGES_LOADED)
        data = b.screenshot(out_png, scale=scale, full_page=full_page)
        return {"load_s": load_s, "ready_s": ready_s, "errors": b.log.errors(),
                "remote_requests": b.log.remote_requests(), "bytes": len(data)}
