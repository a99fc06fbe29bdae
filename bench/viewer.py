"""Check: the live viewer in a real headless browser, offline, with a screenshot of each way in.

1. live: ``posevox run RUN --source sim:OBJECT --frames N --view --view-port W`` (the real
   command, a child process) serves Rerun's web viewer from the installed package and streams
   every frame to it; Debian's Chromium, driven by Playwright (``pip install playwright``; its
   own browser download is never used), opens the printed address, waits, and saves
   ``OUT/live.png``;
2. recording: ``posevox run ... --view OUT/run.rrd`` writes a recording, ``rerun OUT/run.rrd
   --web-viewer`` (the binary in the rerun-sdk wheel) serves it, and the browser saves
   ``OUT/recording.png``.

``--cost``: instead, what viewing costs the chain, on the same frames in one process: each
frame through the chain as ``posevox run`` runs it without ``--view`` and with the stages' maps
kept (as ``--view`` asks), interleaved (which goes first alternates), and the viewer's own time
per frame (a recording file;
Rerun encodes and writes in its own threads), medians in milliseconds, and the bytes a frame
adds to the recording::

    .venv/bin/python bench/viewer.py RUN --object detergent --frames 60 --cost

Every request the page makes to anything but this machine is refused (Playwright routes), so
the screenshots show what the viewer does offline; the refused addresses are listed in the
JSON. Each screenshot is checked for the cloud (at least 5 % of the 3D view drawn darker than
its light background: the points of the bench and the object) and the pose (pixels of the
trusted pose's green ring and stem): the counts are in the JSON, and ``ok`` is false where
either is missing. Look at the PNGs too.

    apt-get install chromium        # Debian's; /usr/bin/chromium
    .venv/bin/pip install playwright
    .venv/bin/python bench/viewer.py RUN --object detergent --frames 20 \\
        --out out/bench/viewer

RUN must be trained on OBJECT in the lab's default cell (e.g. ``posevox generate --object
detergent --n 400 --out data/detergent && posevox train data/detergent --out RUN``). Nothing is
left running: the child is stopped with Ctrl-C (SIGINT), the browser closed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync",
]
TRUSTED_RGB = (29, 185, 84)  # posevox.viz.viewer's ring of a trusted pose


def free_port() -> int:
    """A TCP port no one listens on now (bound and released: a small race, fine here)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _posevox(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "posevox", *args]


def _wait_line(proc: subprocess.Popen[str], needle: str, timeout_s: float) -> list[str]:
    """stderr lines of ``proc`` up to the first holding ``needle``."""
    assert proc.stderr is not None
    seen: list[str] = []
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        line = proc.stderr.readline()
        if not line:
            if proc.poll() is not None:
                raise RuntimeError(f"{proc.args!r}: ended ({proc.returncode}): {''.join(seen)}")
            continue
        seen.append(line)
        if needle in line:
            return seen
    raise RuntimeError(f"no {needle!r} within {timeout_s} s: {''.join(seen)}")


def _stop(proc: subprocess.Popen[str]) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


def screenshot(url: str, out: Path, chromium: str, wait_s: float) -> dict[str, Any]:
    """Open ``url`` in headless Chromium with every request off this machine refused, wait
    ``wait_s`` seconds, save ``out``; the refused and served addresses."""
    from playwright.sync_api import sync_playwright

    refused: list[str] = []
    served: list[str] = []

    def route(r: Any) -> None:
        host = r.request.url.split("/")[2].split(":")[0] if "://" in r.request.url else ""
        if host in ("127.0.0.1", "localhost"):
            served.append(r.request.url.split("?")[0])
            r.continue_()
        else:
            refused.append(r.request.url.split("?")[0])
            r.abort()

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 900})
            page.route("**/*", route)
            t0 = time.monotonic()
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)
            page.wait_for_timeout(wait_s * 1e3)
            page.screenshot(path=str(out))
            seconds = time.monotonic() - t0
        finally:
            browser.close()
    return {"png": str(out), "seconds": round(seconds, 1), "refused": sorted(set(refused)),
            "served": sorted(set(served))}


def check_png(path: Path) -> dict[str, Any]:
    """Pixels of the pose's green ring and stem, and of the cloud, in the 3D view (the left 72 %
    of the page, below the top bar and above the time panel). The cloud is the only large
    drawn area there (the bench's points alone cover about a sixth of the view); the boxes
    and axes are thin lines."""
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB")).astype(np.int32)
    h, w, _ = img.shape
    view = img[int(0.06 * h):int(0.72 * h), :int(0.72 * w)]
    ring = int((np.abs(view - np.array(TRUSTED_RGB)).sum(axis=2) < 60).sum())
    cloud = int((view.max(axis=2) < 200).sum())  # drawn: darker than the light background
    share = cloud / (view.shape[0] * view.shape[1])
    return {"ring_px": ring, "cloud_px": cloud, "cloud_share": round(share, 3),
            "ok": bool(ring >= 30 and share >= 0.05)}


def live(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    port = free_port()
    cmd = _posevox(["run", str(args.run), "--source", f"sim:{args.object}", "--frames",
                    str(args.frames), "--view", "--view-port", str(port), "--out",
                    str(out / "live.jsonl"), "--quiet"])
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env)
    try:
        head = _wait_line(proc, "viewer: http", 300)
        url = head[-1].split("viewer: ", 1)[1].split()[0]
        _wait_line(proc, "serves until Ctrl-C", 600)  # every frame sent
        shot = screenshot(url, out / "live.png", args.chromium, args.wait)
    finally:
        rc = _stop(proc)
    return {"command": " ".join(cmd), "url": url, "exit": rc, **shot,
            **check_png(out / "live.png")}


def recording(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    rrd = out / "run.rrd"
    rrd.unlink(missing_ok=True)
    cmd = _posevox(["run", str(args.run), "--source", f"sim:{args.object}", "--frames",
                    str(args.frames), "--view", str(rrd), "--out", str(out / "rec.jsonl"),
                    "--quiet"])
    subprocess.run(cmd, check=True)
    import rerun_cli  # the rerun-sdk wheel's viewer binary

    binary = Path(rerun_cli.__file__).parent / "rerun"
    web, grpc = free_port(), free_port()
    serve = [str(binary), str(rrd), "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port",
             str(web), "--port", str(grpc)]
    proc = subprocess.Popen(serve, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "BROWSER": "true"})
    try:
        time.sleep(3.0)
        from urllib.parse import quote

        url = f"http://127.0.0.1:{web}/?url={quote(f'rerun+http://127.0.0.1:{grpc}/proxy')}"
        shot = screenshot(url, out / "recording.png", args.chromium, args.wait)
    finally:
        rc = _stop(proc)
    return {"command": " ".join(cmd), "serve": " ".join(serve), "url": url,
            "rrd_bytes": rrd.stat().st_size, "exit": rc, **shot,
            **check_png(out / "recording.png")}


def cost(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    """Median chain time without and with kept maps (interleaved) and the viewer's time."""
    from posevox.runtime.chain import Chain
    from posevox.runtime.inputs import open_input
    from posevox.viz.view_runs import ViewSink
    from posevox.viz.viewer import open_viewer

    source = open_input(f"sim:{args.object}", sim_frames=args.frames)
    frames = list(source)
    source.close()
    plain = Chain.load([str(args.run)], source.T_c2b)
    kept = Chain.load([str(args.run)], source.T_c2b)
    rrd = out / "cost.rrd"
    rrd.unlink(missing_ok=True)
    viewer = open_viewer(rrd)
    sink = ViewSink(viewer, kept)  # sets keep_maps on kept's runs
    t: dict[str, list[float]] = {"chain": [], "chain_keep_maps": [], "view": []}
    same = 0
    for k, f in enumerate(frames):
        if k % 2:  # which goes first alternates: neither gets the warmer caches throughout
            b = kept.process(f)
            a = plain.process(f)
        else:
            a = plain.process(f)
            b = kept.process(f)
        t0 = time.perf_counter()
        sink.write(f, b)
        t["view"].append((time.perf_counter() - t0) * 1e3)
        t["chain"].append(a[0].ms["total"])
        t["chain_keep_maps"].append(b[0].ms["total"])
        pa, pb = a[0].prediction, b[0].prediction
        same += int(pa is not None and pb is not None and (pa.x_m, pa.y_m, pa.yaw_deg) ==
                    (pb.x_m, pb.y_m, pb.yaw_deg))
    sink.close()
    skip = 1  # the first frame pays for first calls (numba, allocations)
    med = {f"{k}_ms_median": round(float(np.median(v[skip:])), 2) for k, v in t.items()}
    p95 = {f"{k}_ms_p95": round(float(np.percentile(v[skip:], 95)), 2) for k, v in t.items()}
    return {"frames": len(frames), "backend": plain.runs[0][1].backend, **med, **p95,
            "same_answers": same, "rrd_bytes_per_frame": rrd.stat().st_size // len(frames),
            "max_points": viewer.config.max_points}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a run trained on --object in the lab")
    ap.add_argument("--object", default="detergent")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--out", type=Path, default=Path("out/bench/viewer"))
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--wait", type=float, default=20.0,
                    help="seconds the page is given to load and draw (software WebGL)")
    ap.add_argument("--only", choices=("live", "recording"), default=None)
    ap.add_argument("--cost", action="store_true",
                    help="measure what viewing costs the chain instead (no browser)")
    args = ap.parse_args()
    if args.cost:
        args.out.mkdir(parents=True, exist_ok=True)
        print(json.dumps({"cost": cost(args, args.out)}, indent=2))
        return 0
    if not Path(args.chromium).exists():
        print(f"{args.chromium}: no such browser (apt-get install chromium)", file=sys.stderr)
        return 2
    try:
        import playwright  # noqa: F401
    except ImportError:
        print("playwright is not installed: pip install playwright (it drives Debian's "
              "chromium; never run 'playwright install')", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {}
    if args.only in (None, "live"):
        report["live"] = live(args, args.out)
    if args.only in (None, "recording"):
        report["recording"] = recording(args, args.out)
    report["ok"] = all(r["ok"] for r in report.values() if isinstance(r, dict))
    (args.out / "viewer.json").write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
