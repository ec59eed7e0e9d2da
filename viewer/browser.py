"""Screenshots of the viewer in headless Chromium with software WebGL (no GPU needed).

Used by the tests and by ``splatrig view --screenshot``. Chromium loads the page,
runs until a virtual-time budget is spent (the page's websocket traffic and the
WebGL frames happen inside it), then writes the PNG.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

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
)


def find_chromium() -> str | None:
    """Path of a Chromium (or Chrome) executable, or None."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def screenshot(
    url: str,
    out: str | Path,
    size: tuple[int, int] = (1024, 768),
    budget_ms: int = 6000,
    timeout_s: float = 40.0,
) -> Path:
    """Open ``url`` headless, let it run ``budget_ms`` of virtual time, save a PNG to ``out``.

    Raises:
        SplatrigError: Chromium is missing, fails, or writes no image.
    """
    exe = find_chromium()
    if exe is None:
        raise SplatrigError(f"no Chromium found (looked for {', '.join(CHROMIUM_NAMES)})")
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="splatrig-chromium-") as profile, atomic_path(out) as tmp:
        png = Path(profile) / "screenshot.png"  # Chromium picks the format by extension
        cmd = [
            exe,
            *FLAGS,
            f"--user-data-dir={profile}",
            f"--window-size={size[0]},{size[1]}",
            f"--virtual-time-budget={budget_ms}",
            f"--screenshot={png}",
            url,
        ]
        try:
            run = subprocess.run(
                cmd, capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL
            )
        except subprocess.TimeoutExpired:
            raise SplatrigError(f"Chromium did not finish within {timeout_s:.0f} s", out) from None
        if run.returncode != 0 or not png.exists() or png.stat().st_size == 0:
            tail = (run.stderr or "").strip().splitlines()[-3:]
            raise SplatrigError(
                f"Chromium wrote no screenshot (exit {run.returncode}): {' | '.join(tail)}", out
            )
        shutil.copyfile(png, tmp)
    return out
