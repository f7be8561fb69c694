"""``graindrill view --web FILE`` serves a recording to Rerun's web viewer: headless Chromium
(the Debian package ``chromium``, driven over the DevTools protocol) opens the printed
address, downloads the file, and the viewer draws the recording: the machine's blue screws
(the recording's ``SCREW_COLOR``) appear in its 3-D view. Slow (the viewer's WebAssembly in a
software rasterizer takes about a minute here): ``-m slow``."""

from __future__ import annotations

import asyncio
import base64
import io
import json
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshots(url: str, until, timeout: float, out: Path) -> np.ndarray:
    """Screenshots (RGB arrays) of ``url`` in headless Chromium every 5 s until ``until(img)``."""
    websockets = pytest.importorskip("websockets")
    from PIL import Image

    port = free_port()
    chrome = subprocess.Popen([shutil.which("chromium"), "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                               "--enable-unsafe-swiftshader", "--window-size=1280,800", f"--remote-debugging-port={port}",
                               f"--user-data-dir={out.parent / 'chromium'}", url], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ws = None
        for _ in range(100):
            try:
                pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=2))
                ws = next(p["webSocketDebuggerUrl"] for p in pages if p["type"] == "page")
                break
            except Exception:
                time.sleep(0.3)
        assert ws, "chromium's DevTools endpoint did not come up"

        async def run() -> np.ndarray:
            async with websockets.connect(ws, max_size=100_000_000) as c:
                img = None
                t0 = time.time()
                k = 0
                while time.time() - t0 < timeout:
                    await asyncio.sleep(5)
                    k += 1
                    await c.send(json.dumps({"id": k, "method": "Page.captureScreenshot", "params": {"format": "png"}}))
                    while True:
                        m = json.loads(await c.recv())
                        if m.get("id") == k:
                            break
                    png = base64.b64decode(m["result"]["data"])
                    out.write_bytes(png)
                    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
                    if until(img):
                        break
                return img

        return asyncio.run(run())
    finally:
        chrome.terminate()
        chrome.wait(timeout=10)


def screw_share(img: np.ndarray) -> float:
    """Share of the picture in the screws' blue (90, 130, 200), however shaded."""
    r, g, b = (img[..., i].astype(float) for i in range(3))
    return float(((b - r > 60) & (g - r > 20) & (b > g + 30)).mean())


def test_view_web_serves_the_recording_to_the_browser_viewer(tmp_path):
    if shutil.which("chromium") is None:
        pytest.skip("no chromium (apt-get install chromium)")
    rrd = tmp_path / "drill.rrd"
    r = subprocess.run([sys.executable, "-m", "graindrill", "task", "drill", "--grain", "rft", "--test", "--time-limit", "0.05",
                        "--episodes", "2", "--rrd", str(rrd)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    web, grpc, files = free_port(), free_port(), free_port()
    view = subprocess.Popen([sys.executable, "-m", "graindrill", "view", "--web", str(rrd), "--web-port", str(web),
                             "--grpc-port", str(grpc), "--file-port", str(files)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = view.stdout.readline()
        url = re.search(r"open (http://\S+)", line).group(1)
        for _ in range(100):  # the viewer's HTTP server is up
            try:
                urllib.request.urlopen(url, timeout=2).read(100)
                break
            except Exception:
                time.sleep(0.3)
        img = screenshots(url, lambda im: screw_share(im) > 0.01, 180.0, tmp_path / "viewer.png")
        print(f"screenshot {tmp_path / 'viewer.png'}: screw-blue share {screw_share(img):.3f}, grey levels {img.std():.1f}")
        assert img.std() > 20  # not a blank page
        assert screw_share(img) > 0.01, "the viewer did not draw the recording's machine"
    finally:
        view.terminate()  # SIGTERM: graindrill stops the viewer server and exits 130
        _, err = view.communicate(timeout=30)
    assert f"GET /{rrd.name}" in err and " 200 " in err  # the page downloaded the recording
