"""``posevox demo`` (what ``make demo`` runs) on tiny settings: every step, ending with the live
chain on the lab's camera served by the backend it names."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from posevox.cli.main import main


def test_the_demo_ends_with_posevox_run_and_names_its_backend(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--n", "10", "--epochs", "1", "--scenes", "1",
            "--live", "2"]
    assert main(argv) == 0
    said = capsys.readouterr().out
    summary = json.loads((out / "demo.json").read_text())
    live = summary["live"]
    onnx = all(importlib.util.find_spec(m) for m in ("onnx", "onnxruntime"))
    # with the onnx extra (make demo installs it) ONNX Runtime serves, INT8 where its graphs
    # passed train's check; without it torch, and the line says how to get ONNX Runtime
    assert live["backend"] in (("onnx-int8", "onnx") if onnx else ("torch",))
    if onnx:
        assert (out / "run" / "onnx" / "stage1.onnx").is_file()
        assert ("INT8" in summary["int8"]) or ("no INT8 graphs" in summary["int8"])
    else:
        assert "posevox[onnx]" in summary["int8"]
    assert f"served by {live['backend']}" in said and "6/6" in said
    assert live["command"].startswith(f"posevox run {out / 'run'} --source sim:watering_pot")
    lines = [json.loads(s) for s in (out / "run.jsonl").read_text().splitlines()]
    assert len(lines) == live["frames"] == 2 and all(r["object"] for r in lines)
