"""Headless Chromium with software WebGL (no GPU needed), driven over the DevTools protocol.

Used by the tests and by ``splatrig view --screenshot``. One browser stays open on the
viewer's page, so a screenshot after a change on the server shows the live update the
page received over its websocket, exactly as a user's browser would.
"""

from __future__ import annotations

import base64
import contextlib
import io
import itertools
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from splatrig.atomic import atomic_path
from splatrig.errors import SplatrigError

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")

#: Headless, software-rendered WebGL (SwiftShader), and no calls home.
FLAGS = (
    "--headless=new",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-sandbox",
    "--disable-gpu-sandbox",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
    "--mute-audio",
    "--disable-dev-shm-usage",  # small /dev/shm in containers
)


def find_chromium() -> str | None:
    """Path of a Chromium (or Chrome) executable, or None."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


class Browser:
    """A headless Chromium showing one page of ``size`` (width, height) pixels.

    Use as a context manager; :meth:`open` a URL, then :meth:`capture` PNGs.

    Raises:
        SplatrigError: Chromium is missing or does not start within ``timeout_s``.
    """

    def __init__(self, size: tuple[int, int] = (1280, 720), timeout_s: float = 30.0) -> None:
        from websockets.sync.client import connect

        exe = find_chromium()
        if exe is None:
            raise SplatrigError(f"no Chromium found (looked for {', '.join(CHROMIUM_NAMES)})")
        self.size, self.timeout_s = size, timeout_s
        self._ids = itertools.count(1)
        self._events: list[dict] = []
        self._profile = Path(tempfile.mkdtemp(prefix="splatrig-chromium-"))
        # Its own session, so close() can stop the helper processes (GPU, renderer, crash
        # handler) that keep writing into the profile after the main process has gone.
        self._proc = subprocess.Popen(
            [
                exe,
                *FLAGS,
                f"--user-data-dir={self._profile}",
                f"--window-size={size[0]},{size[1]}",
                "--remote-debugging-port=0",
                "about:blank",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        self._session = None
        try:
            port, path = self._devtools_address()
            self._ws = connect(f"ws://127.0.0.1:{port}{path}", max_size=None, open_timeout=timeout_s)
        except BaseException:
            self.close()
            raise

    def _devtools_address(self) -> tuple[str, str]:
        """Chromium writes its port and browser path to ``DevToolsActivePort`` once listening."""
        marker = self._profile / "DevToolsActivePort"
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise SplatrigError(f"Chromium exited at start-up (code {self._proc.returncode})")
            lines = marker.read_text().split() if marker.exists() else []
            if len(lines) == 2:
                return lines[0], lines[1]
            time.sleep(0.05)
        raise SplatrigError(f"Chromium did not start within {self.timeout_s:.0f} s")

    def _call(self, method: str, params: dict | None = None, session: bool = False) -> dict:
        """Send one DevTools command and return its result (events meanwhile are kept)."""
        msg_id = next(self._ids)
        msg = {"id": msg_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = self._session
        self._ws.send(json.dumps(msg))
        reply = self._receive(lambda m: m.get("id") == msg_id, method)
        if "error" in reply:
            raise SplatrigError(f"Chromium refused {method}: {reply['error'].get('message')}")
        return reply.get("result", {})

    def _receive(self, wanted: Callable[[dict], bool], what: str) -> dict:
        """The next message satisfying ``wanted`` (earlier events first), within the timeout."""
        for i, event in enumerate(self._events):
            if wanted(event):
                return self._events.pop(i)
        deadline = time.monotonic() + self.timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SplatrigError(f"Chromium did not answer {what} within {self.timeout_s:.0f} s")
            try:
                message = json.loads(self._ws.recv(timeout=left))
            except TimeoutError:
                raise SplatrigError(f"Chromium did not answer {what} within {self.timeout_s:.0f} s") from None
            if wanted(message):
                return message
            if "method" in message:
                self._events.append(message)

    def open(self, url: str) -> None:
        """Open ``url`` in a new page of the browser's size and wait until it has loaded."""
        target = self._call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self._session = self._call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        w, h = self.size
        metrics = {"width": w, "height": h, "deviceScaleFactor": 1, "mobile": False}
        self._call("Emulation.setDeviceMetricsOverride", metrics, session=True)
        self._call("Page.enable", session=True)
        self._events.clear()
        self._call("Page.navigate", {"url": url}, session=True)
        self._receive(lambda m: m.get("method") == "Page.loadEventFired", f"loading {url}")

    def evaluate(self, expression: str) -> object:
        """Run JavaScript in the page; its (JSON) value."""
        result = self._call(
            "Runtime.evaluate", {"expression": expression, "returnByValue": True}, session=True
        )
        return result.get("result", {}).get("value")

    def capture(self) -> bytes:
        """The page as PNG bytes, now."""
        return base64.b64decode(self._call("Page.captureScreenshot", {"format": "png"}, session=True)["data"])

    def capture_when(
        self, ready: Callable[[bytes], bool], timeout_s: float = 30.0, every_s: float = 0.5
    ) -> bytes:
        """Capture repeatedly until ``ready(png)``; the last capture if it never is."""
        deadline = time.monotonic() + timeout_s
        png = self.capture()
        while not ready(png) and time.monotonic() < deadline:
            time.sleep(every_s)
            png = self.capture()
        return png

    def capture_settled(self, timeout_s: float = 30.0, settle_s: float = 2.0) -> bytes:
        """Capture once the page has stopped changing for ``settle_s`` (at most ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        last, since = self.capture(), time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.5)
            png = self.capture()
            if png != last:
                last, since = png, time.monotonic()
            elif time.monotonic() - since >= settle_s:
                break
        return last

    def close(self) -> None:
        """Quit Chromium and all its helper processes, then remove its profile."""
        ws = getattr(self, "_ws", None)
        if ws is not None:
            ws.close()
        self._signal_group(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._proc.wait(timeout=10)
        self._signal_group(signal.SIGKILL)
        self._proc.wait()
        # A helper killed a moment ago may still be flushing a file: retry, then give up
        # quietly (a stray temporary folder is not worth failing the caller for).
        for _ in range(20):
            shutil.rmtree(self._profile, ignore_errors=True)
            if not self._profile.exists():
                return
            time.sleep(0.25)

    def _signal_group(self, sig: signal.Signals) -> None:
        with contextlib.suppress(ProcessLookupError):  # the whole group has already exited
            os.killpg(self._proc.pid, sig)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: Page elements over the WebGL canvas, as (x0, y0, x1, y1) with negative x from the right:
#: viser's control panel (top right) and its "software WebGL" notice (top left).
OVERLAYS = ((-340, 0, None, None), (0, 0, 330, 170))


def canvas_pixels(png: bytes) -> np.ndarray:
    """(H, W, 3) int16 RGB of a viewer screenshot with :data:`OVERLAYS` painted white."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16).copy()
    for x0, y0, x1, y1 in OVERLAYS:
        img[y0:y1, x0:x1] = 255
    return img


def drawn(img: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels that are not the white background (the character, the bones)."""
    return (np.abs(img - 255).max(axis=2) > 60) & (img.min(axis=2) < 200)


def dismiss_notifications(browser: Browser) -> None:
    """Close viser's pop-up notices (e.g. "software WebGL rendering detected")."""
    browser.evaluate("document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")


def save_png(png: bytes, out: str | Path) -> Path:
    """Write PNG bytes to ``out`` atomically."""
    out = Path(out)
    with atomic_path(out) as tmp:
        tmp.write_bytes(png)
    return out
