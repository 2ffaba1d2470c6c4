"""Looking at rendered pages: headless Chromium screenshots and the colours that tell the scene's parts
apart (shared by the viewer's and the executor's tests)."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest


def chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def screenshot(page: Path, out: Path, size=(1000, 700)) -> np.ndarray:
    from PIL import Image

    browser = chromium()
    if browser is None:
        pytest.skip("no Chromium: install it with `apt-get install -y chromium` to run the browser test")
    profile = tempfile.mkdtemp(prefix="sydebo-chromium-")
    try:
        result = subprocess.run(
            [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", "--enable-unsafe-swiftshader", "--use-gl=angle", "--use-angle=swiftshader",
             "--virtual-time-budget=8000", f"--screenshot={out}", f"--window-size={size[0]},{size[1]}",
             page.resolve().as_uri()], capture_output=True, timeout=120)
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    if result.returncode != 0 or not out.is_file():
        pytest.skip(f"Chromium could not render headless (exit {result.returncode}): {result.stderr[-300:]!r}")
    return np.asarray(Image.open(out).convert("RGB")).astype(int)


def colour_pixels(image: np.ndarray) -> dict[str, int]:
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return {
        "orange": int(((r > 150) & (g > 40) & (g < 0.75 * r) & (b < 0.35 * r)).sum()),  # the KUKA links
        "red": int(((r > 120) & (g < 0.3 * r) & (b < 0.3 * r)).sum()),  # the red boxes
        "brown": int(((r > 90) & (g > 0.55 * r) & (g < 0.85 * r) & (b > 0.3 * r) & (b < 0.6 * r)).sum()),  # tables
    }
