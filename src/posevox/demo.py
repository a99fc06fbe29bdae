"""The main job on the simulated lab: generate, look, train, evaluate, predict on a new scene,
then serve the run live as ``posevox run`` does.

``make demo`` runs :func:`run_demo` with its defaults. Every step writes into one folder and is
resumable: a second run reuses the dataset and the trained run it finds there (they are checked to
match the config) instead of redoing them. After training, the run's INT8 graphs are made and
checked as ``posevox train`` makes them (where ONNX Runtime is installed: ``make demo`` installs
the ``onnx`` extra), so that the last step, the live chain on the lab's camera
(``posevox run RUN --source sim:OBJECT``), is served as the README measures it; it says which
backend served.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from posevox._io import atomic_write_json
from posevox.config import config_to_dict, save_config
from posevox.errors import ConfigError
from posevox.frames import angle_diff_deg

__all__ = ["DemoConfig", "run_demo"]


@dataclass(frozen=True)
class DemoConfig:
    """What the demo does (saved as OUT/demo_config.json).

    Attributes:
        object: a built-in object (``posevox.lab.object_names()``) or a coloured mesh file.
        n: samples to generate (split 60/20/20 into train, validation and test, as the paper).
        seed: seed of the dataset, the training and the fresh scene.
        preset: the training preset ("fast" on CPUs).
        epochs: overrides both stages' epochs (None = the preset's).
        markers: the MoCap markers are on the object (the paper's marked object).
        n_scenes: fresh scenes (never seen in training) to predict on at the end.
        n_live: frames of the lab's camera the live chain answers at the end (``posevox run``).
    """

    object: str = "watering_pot"
    n: int = 1000
    seed: int = 0
    preset: str = "fast"
    epochs: int | None = None
    markers: bool = True
    n_scenes: int = 3
    n_live: int = 5

    def __post_init__(self) -> None:
        if self.n < 10:
            raise ConfigError(f"demo: n must be at least 10 (train, val and test), got {self.n}")
        if self.epochs is not None and self.epochs < 1:
            raise ConfigError(f"demo: epochs must be >= 1, got {self.epochs}")
        if self.n_scenes < 0:
            raise ConfigError(f"demo: n_scenes must be >= 0, got {self.n_scenes}")
        if self.n_live < 0:
            raise ConfigError(f"demo: n_live must be >= 0, got {self.n_live}")


def _say(msg: str) -> None:
    print(f"[posevox demo] {msg}", flush=True)


def run_demo(cfg: DemoConfig, out: str | Path, *, progress: bool = True) -> dict[str, Any]:
    """Run the whole chain on the simulated lab and return a summary (also OUT/demo.json).

    Steps: generate ``cfg.n`` samples of ``cfg.object`` (OUT/data), draw six of them
    (OUT/samples.png), train both stages (OUT/run) and make its INT8 graphs as ``posevox train``
    does, evaluate on the test split with the paper's Table I metrics (printed beside the
    paper's row), predict on ``cfg.n_scenes`` fresh scenes, and answer ``cfg.n_live`` frames of
    the lab's camera with the live chain, as ``posevox run OUT/run --source sim:OBJECT`` does
    (OUT/run.jsonl), saying which backend served.
    """
    from posevox.lab.generate import GenerateConfig, generate_dataset
    from posevox.lab.lab import LabConfig
    from posevox.runs import RUN_FILES
    from posevox.training.evaluate import evaluate, format_table
    from posevox.training.train import train
    from posevox.viz.show import show_dataset

    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    save_config(cfg, root / "demo_config.json")
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    lab_cfg = LabConfig(object=cfg.object, markers=cfg.markers)
    gen = GenerateConfig(lab=lab_cfg, n=cfg.n, seed=cfg.seed)
    data = root / "data"
    mode = "resume" if (data / "dataset.json").exists() else "new"
    _say(f"1/6 generating {cfg.n} samples of '{cfg.object}' in {data} ({mode})")
    t = time.perf_counter()
    generate_dataset(gen, data, mode=mode, progress=progress)
    timings["generate_s"] = time.perf_counter() - t

    picture = show_dataset(data, samples=6, out=root / "samples.png", seed=cfg.seed)
    _say(f"2/6 a picture of six samples: {picture}")

    run = root / "run"
    t = time.perf_counter()
    if all((run / f).exists() for f in RUN_FILES):
        _say(f"3/6 reusing the finished run in {run}")
    else:
        _say(f"3/6 training the '{cfg.preset}' preset into {run}")
        train(
            data, run, preset=cfg.preset, epochs=cfg.epochs, seed=cfg.seed,
            resume=run.exists(), progress=progress,
        )
    int8_line = _int8(run)
    _say(int8_line)
    timings["train_s"] = time.perf_counter() - t

    _say("4/6 evaluating on the test split (the paper's Table I metrics)")
    result = evaluate(run, data, "test", progress=progress)
    print(format_table(result), flush=True)

    _say(f"5/6 predicting on {cfg.n_scenes} fresh scenes (seed {cfg.seed + 1}, never trained on)")
    scenes = _fresh_scenes(cfg, run, replace(lab_cfg, markers=False))
    live = _serve(cfg, run, root / "run.jsonl") if cfg.n_live else None
    timings["total_s"] = time.perf_counter() - t0
    summary = {
        "config": config_to_dict(cfg),
        "evaluation": result,
        "fresh_scenes": scenes,
        "int8": int8_line,
        "live": live,
        "timings": timings,
        "files": {"data": str(data), "run": str(run), "samples_png": str(picture)},
    }
    atomic_write_json(root / "demo.json", summary)
    _say(f"done in {timings['total_s']:.0f} s; summary in {root / 'demo.json'}")
    return json.loads(json.dumps(summary))


def _int8(run: Path) -> str:
    """The run's INT8 graphs made and checked on its validation split, as ``posevox train``
    makes them (kept where current ones are there); the line saying how they did, or why there
    are none (ONNX Runtime missing: then ``posevox run`` serves torch)."""
    from posevox.errors import PoseVoxError
    from posevox.runs import RunFolder
    from posevox.runtime.backends import int8_current
    from posevox.training.int8 import int8_unavailable, make_int8

    why = int8_unavailable(run)
    if why is not None:
        return f"no INT8 graphs: {why}"
    if int8_current(RunFolder.open(run)):
        return f"INT8 graphs of the current weights already in {run / 'onnx'}"
    try:
        return str(make_int8(run)["line"])
    except PoseVoxError as err:
        return f"no INT8 graphs: {err} (posevox run serves the float graphs)"


def _fresh_scenes(cfg: DemoConfig, run: Path, lab_cfg: Any) -> list[dict[str, Any]]:
    """The run's estimate on ``cfg.n_scenes`` new lab scenes (seed + 1), each printed."""
    from posevox.lab.lab import Lab
    from posevox.runtime import Estimator

    est = Estimator.load(run)
    lab = Lab(lab_cfg, seed=cfg.seed + 1)
    scenes = []
    for k in range(cfg.n_scenes):
        s = lab.sample(np.random.default_rng([cfg.seed + 1, 10_000 + k]))
        t = time.perf_counter()
        p = est.predict(s.points_c(), lab.T_c2b)
        ms = 1000.0 * (time.perf_counter() - t)
        err_xy_cm = 100.0 * float(np.hypot(p.x_m - s.x_m, p.y_m - s.y_m))
        err_yaw = abs(float(angle_diff_deg(p.yaw_deg, s.yaw_deg)))
        scenes.append(
            {"truth": {"x_m": s.x_m, "y_m": s.y_m, "yaw_deg": s.yaw_deg},
             "prediction": p.to_json(), "error_xy_cm": err_xy_cm, "error_yaw_deg": err_yaw,
             "ms": ms}
        )
        print(
            f"  scene {k}: truth x={s.x_m:.3f} m y={s.y_m:.3f} m yaw={s.yaw_deg:6.1f} deg | "
            f"{'predicted' if p.ok else 'no confident pose, best guess'} x={p.x_m:.3f} "
            f"y={p.y_m:.3f} yaw={p.yaw_deg:6.1f} conf={p.confidence:.2f} (threshold "
            f"{p.threshold:.2f}) | error {err_xy_cm:.2f} cm, {err_yaw:.1f} deg, {ms:.0f} ms",
            flush=True,
        )
    return scenes


def _serve(cfg: DemoConfig, run: Path, lines: Path) -> dict[str, Any]:
    """``posevox run RUN --source sim:OBJECT --frames N --out LINES`` through the library (the
    chain as the command builds it by default: ``auto`` backend, stage 1's rule-out, the bench
    fit kept for 30 frames); which backend served and the chain's median time a frame."""
    from posevox.runtime.chain import Chain
    from posevox.runtime.config import LIVE_DEFAULTS
    from posevox.runtime.inputs import open_input
    from posevox.runtime.live import run_source
    from posevox.runtime.sinks import JsonlSink

    command = (f"posevox run {run} --source sim:{cfg.object} --frames {cfg.n_live} "
               f"--seed {cfg.seed + 2} --out {lines}")
    _say(f"6/6 the live chain on the lab's camera: {command}")
    source = open_input(f"sim:{cfg.object}", sim_frames=cfg.n_live, seed=cfg.seed + 2)
    chain = Chain.load([str(run)], source.T_c2b, LIVE_DEFAULTS)  # as posevox run
    ms: list[float] = []
    summary = run_source(chain, source, [JsonlSink(lines)], max_frames=cfg.n_live,
                         on_frame=lambda _f, answers: ms.extend(
                             a.ms["total"] for a in answers if "total" in a.ms))
    backend = chain.runs[0][1].backend
    served = {"onnx-int8": "ONNX Runtime, the INT8 graphs", "onnx": "ONNX Runtime, float",
              "torch": "torch (install the onnx extra for the INT8 graphs)"}.get(backend, backend)
    warm = ms[1:] if len(ms) > 1 else ms  # the first frame also starts the sessions
    median = float(np.median(warm)) if warm else float("nan")
    answered = summary.answers - sum(summary.skipped.values())
    print(f"  served by {backend} ({served}): {summary.frames} frames, {answered} answered, "
          f"median {median:.1f} ms a frame after the first (the chain's own time); lines in "
          f"{lines}", flush=True)
    return {"command": command, "backend": backend, "frames": summary.frames,
            "answered": answered, "median_ms": round(median, 2), "lines": str(lines)}
