"""Which INT8 graphs keep the pose (issue 30): the same runs quantised several ways, each checked
as ``posevox train`` checks its graphs (:func:`posevox.training.int8.check_int8`: the float and
the INT8 graphs on the run's validation split, the within share, the trusted wrong answers and
the median and mean position and yaw errors), each graph kind's time per call beside.

Variants (``--variants``, :data:`VARIANTS`): the default (MinMax ranges from 64 training
samples, every convolution in 8 bits, the large fully connected layer dynamically quantised),
more calibration samples, other range methods, the fully connected layers in float, and each
stage's layers in float (``--stages``: all of one stage's; ``--layers``: one at a time) to tell
which 8-bit layers cost the position.
Each variant is made in a copy of the run under ``--work`` (the run itself is never written).

    nice -n 10 .venv/bin/python bench/int8_variants.py --runs RUN [RUN ...] \\
        --work /work/cache/speed/int8 --layers --out /work/cache/speed/int8/variants.json

Prints a table and writes JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "n256": {"n": 256},
    "n512": {"n": 512},
    "percentile": {"method": "percentile"},
    "entropy": {"method": "entropy"},
    "fc_float": {"dynamic_fc": False},
}


def _log(msg: str) -> None:
    print(f"[int8 {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def copy_run(run: Path, dst: Path) -> Path:
    """The run's files a check needs (config, stats, weights, reference, float graphs) in
    ``dst``, made once; its training datasets stay where ``stats.json`` names them."""
    if (dst / "stats.json").exists():
        return dst
    tmp = dst.with_name(f".{dst.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(run, tmp, ignore=shutil.ignore_patterns("checkpoint", "cache", "*.int8.onnx",
                                                            "restarted-*", "*.png"))
    tmp.rename(dst)
    return dst


def graph_ms(run: Path, repeats: int = 30) -> dict[str, float]:
    """Median ms of one ONNX Runtime call (one thread) of each INT8 rest graph on zeros of its
    inputs' shapes at batch 1 (the cost of what stays in float)."""
    import onnxruntime as ort

    out = {}
    for k, name in ((1, "stage1_map.int8.onnx"), (2, "stage2_patches.int8.onnx")):
        so = ort.SessionOptions()
        so.intra_op_num_threads = so.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(run / "onnx" / name), so,
                                    providers=["CPUExecutionProvider"])
        feeds = {i.name: np.random.default_rng(0).random(
            [d if isinstance(d, int) else 1 for d in i.shape]).astype(np.float32)
            for i in sess.get_inputs()}
        sess.run(None, feeds)
        ts = []
        for _ in range(repeats):
            t0 = time.thread_time()
            sess.run(None, feeds)
            ts.append(time.thread_time() - t0)
        out[f"stage{k}_ms"] = round(float(np.median(ts)) * 1e3, 4)
    return out


def measure(run: Path, work: Path, name: str, options: dict[str, Any]) -> dict[str, Any]:
    """One variant of one run: made in a copy, checked, its graphs timed."""
    from posevox.training.int8 import make_int8

    dst = copy_run(run, work / run.parent.name / run.name / name)
    opts = dict(options)
    n = int(opts.pop("n", 64))
    t0 = time.perf_counter()
    res = make_int8(dst, n=n, **opts)
    check = res["check"]
    keep = ("n", "right", "share_right", "trusted_wrong", "median_e_xy_cm", "mean_e_xy_cm",
            "median_yaw_err_deg", "mean_yaw_err_deg", "n_errors")
    return {"run": str(run), "variant": name, "options": options, "passed": check["passed"],
            "decided": check["decided"], "float": {k: check["float"].get(k) for k in keep},
            "int8": {k: check["int8"].get(k) for k in keep}, **graph_ms(dst),
            "seconds": round(time.perf_counter() - t0, 1)}


def layer_variants(run: Path, work: Path, stages: tuple[int, ...] = (1, 2)
                   ) -> dict[str, dict[str, Any]]:
    """Each convolution of the stages' rest graphs kept in float alone (the layers read from a
    copy of the run: its graphs are exported there where missing, never in the run)."""
    from posevox.runtime.quantize import rest_layers

    layers = rest_layers(copy_run(run, work / run.parent.name / run.name / "default"))
    return {f"float_s{k}{name.replace('/', '_')}": {"float_nodes": {k: [name]}}
            for k, names in layers.items() if k in stages for name in names}


def stage_variants(run: Path, work: Path) -> dict[str, dict[str, Any]]:
    """One stage's convolutions all in float (the other stage's in 8 bits): which stage's
    8-bit layers cost the pose."""
    from posevox.runtime.quantize import rest_layers

    layers = rest_layers(copy_run(run, work / run.parent.name / run.name / "default"))
    return {f"stage{k}_float": {"float_nodes": {k: names}} for k, names in layers.items()}


def _named(known: dict[str, dict[str, Any]], token: str) -> dict[str, Any]:
    """A variant by name, or ``nodesK:NAME,NAME``: those nodes of stage K's rest graph in
    float (any node, e.g. a Concat)."""
    if token.startswith("nodes") and ":" in token:
        head, names = token.split(":", 1)
        return {"float_nodes": {int(head[5:]): names.split(",")}}
    return known[token]


def combine(options: list[dict[str, Any]]) -> dict[str, Any]:
    """Variants' options as one (their layers in float together)."""
    out: dict[str, Any] = {}
    for o in options:
        for k, v in o.items():
            if k == "float_nodes":
                nodes = out.setdefault("float_nodes", {})
                for stage, names in v.items():
                    nodes[stage] = [*nodes.get(stage, []), *names]
            else:
                out[k] = v
    return out


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| run | variant | within f / q | median x, y cm f / q | mean x, y cm f / q | "
            "median yaw deg f / q | mean yaw deg f / q | passed | stage 1 / 2 ms |")
    lines = [head, "|" + "---|" * 9]
    def pair(r: dict[str, Any], key: str, fmt: str = ".3f") -> str:
        f, q = r["float"][key], r["int8"][key]
        return f"{f:{fmt}} / {q:{fmt}}" if f is not None and q is not None else "-"

    for r in rows:
        f, q = r["float"], r["int8"]
        lines.append(f"| {Path(r['run']).parent.name}/{Path(r['run']).name} | {r['variant']} | "
                     f"{f['right']} / {q['right']} of {f['n']} | {pair(r, 'median_e_xy_cm')} | "
                     f"{pair(r, 'mean_e_xy_cm')} | {pair(r, 'median_yaw_err_deg', '.2f')} | "
                     f"{pair(r, 'mean_yaw_err_deg', '.2f')} | "
                     f"{'yes' if r['passed'] else 'no'} | "
                     f"{r['stage1_ms']:.2f} / {r['stage2_ms']:.2f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", nargs="+", type=Path, required=True)
    ap.add_argument("--work", type=Path, default=Path("out/bench/int8_variants"))
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS),
                    help=f"of {', '.join(VARIANTS)}, stageK_float, float_sK_LAYER (the layers' "
                    "names with / as _), nodesK:NAME,NAME (any nodes of stage K's graph), or "
                    "several joined by + (e.g. n256+stage2_float)")
    ap.add_argument("--layers", type=int, nargs="*", choices=[1, 2], metavar="STAGE",
                    help="also each convolution of these stages' rest graphs (default both) "
                    "in float, one at a time")
    ap.add_argument("--stages", action="store_true",
                    help="also each stage's convolutions all in float")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    rows = []
    for run in args.runs:
        known = {**VARIANTS, **stage_variants(run, args.work), **layer_variants(run, args.work)}
        todo = {v: combine([_named(known, p) for p in v.split("+")]) for v in args.variants}
        if args.stages:
            todo.update(stage_variants(run, args.work))
        if args.layers is not None:
            todo.update(layer_variants(run, args.work, tuple(args.layers or (1, 2))))
        for name, options in todo.items():
            _log(f"{run} {name}")
            rows.append(measure(run, args.work, name, options))
            _log(f"  {rows[-1]['decided']}")
    print(table(rows))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
