"""The viewer's record: ``jaxwork view`` on a scores table, timed from the command's start to the first paint of
the scene in headless Chromium (Playwright), the page's JS heap (CDP ``Performance.getMetrics``), a screenshot,
and the ``--export`` page opened from disk with its own screenshot. Prints one JSON object as its last line.

    python scripts/viewer_shots.py MESH MAP SCORES [--shot docs/img/viewer.png] [--export-shot FILE.png]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def scene_std(png: bytes) -> float:
    """Pixel standard deviation of the left two thirds of a screenshot (the 3D view, not the control panel)."""
    import matplotlib.image

    img = np.asarray(matplotlib.image.imread(io.BytesIO(png), format="png"))[..., :3]
    return float(img[60:, : img.shape[1] * 2 // 3].std())


FIRST_DRAW = """(() => {
  // The time (performance.now(), ms since navigation) of the first instanced draw call: the grasp glyphs' pads.
  for (const api of [window.WebGL2RenderingContext, window.WebGLRenderingContext]) {
    if (!api) continue;
    for (const name of ["drawElementsInstanced", "drawArraysInstanced"]) {
      const original = api.prototype[name];
      if (!original) continue;
      api.prototype[name] = function (...args) {
        if (window.__firstInstancedDraw === undefined) window.__firstInstancedDraw = performance.now();
        return original.apply(this, args);
      };
    }
  }
})();"""


def close_notifications(page) -> None:
    """Close the 'Software WebGL rendering detected' notice (headless Chromium renders with SwiftShader)."""
    notice = page.locator("div", has_text="Software WebGL rendering detected").locator("button")
    try:
        notice.last.click(timeout=2000)
    except Exception:  # noqa: BLE001 (no notice)
        pass


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("mesh")
    parser.add_argument("stiffness")
    parser.add_argument("scores")
    parser.add_argument("--top", type=int, default=200)
    parser.add_argument("--port", type=int, default=8765)
    parser.add_argument("--shot")
    parser.add_argument("--export-shot")
    parser.add_argument("--wait", type=float, default=4.0, help="seconds to let the scene settle before the shot")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    record = {}
    profile = tempfile.mkdtemp(prefix="jaxwork-chromium-")
    command = [sys.executable, "-m", "jaxwork.cli", "view", args.mesh, "--stiffness", args.stiffness, "--scores",
               args.scores, "--top", str(args.top), "--port", str(args.port)]
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(profile, executable_path="/usr/bin/chromium",
                                                       args=CHROMIUM_ARGS, headless=True,
                                                       viewport={"width": 1280, "height": 800})
        page = context.new_page()
        page.add_init_script(FIRST_DRAW)
        errors = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        start = time.perf_counter()
        server = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            url = None
            for line in server.stdout:
                if line.startswith("jaxwork view: http"):
                    url = line.split(": ", 1)[1].strip()
                    break
            if url is None:
                raise SystemExit(f"jaxwork view did not start: {server.stderr.read()}")
            record["served_s"] = time.perf_counter() - start
            navigated = time.perf_counter() - start
            page.goto(url)
            page.wait_for_function("window.__firstInstancedDraw !== undefined", timeout=120_000)
            record["first_paint_s"] = navigated + page.evaluate("window.__firstInstancedDraw") / 1000
            print(json.dumps(record), file=sys.stderr, flush=True)
            cdp = context.new_cdp_session(page)
            cdp.send("Performance.enable")
            page.wait_for_timeout(args.wait * 1000)
            metrics = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
            record["js_heap_used_mb"] = metrics["JSHeapUsedSize"] / 2**20
            record["js_heap_total_mb"] = metrics["JSHeapTotalSize"] / 2**20
            close_notifications(page)
            page.wait_for_timeout(500)
            shot = page.screenshot(timeout=180_000)
            record["screenshot_std"] = scene_std(shot)
            if args.shot:
                with open(args.shot, "wb") as f:
                    f.write(shot)
            record["console_errors"] = errors
        finally:
            server.terminate()
            server.wait(timeout=30)
        if args.export_shot:
            html = os.path.join(profile, "scene.html")
            export = subprocess.run([*command[:-2], "--export", html], capture_output=True, text=True)
            if export.returncode != 0:
                raise SystemExit(export.stderr)
            record["export_mb"] = os.path.getsize(html) / 2**20
            page = context.new_page()
            requests = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto("file://" + html)
            page.wait_for_selector("canvas")
            page.wait_for_timeout(args.wait * 1000)
            close_notifications(page)
            shot = page.screenshot(timeout=180_000)
            record["export_screenshot_std"] = scene_std(shot)
            record["export_network_requests"] = [u for u in requests if not u.startswith(("file:", "data:", "blob:"))]
            with open(args.export_shot, "wb") as f:
                f.write(shot)
        context.close()
    shutil.rmtree(profile, ignore_errors=True)
    print(json.dumps(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
