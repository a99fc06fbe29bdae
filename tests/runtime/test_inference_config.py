"""The inference options: one frozen, checked config; written beside results and read back
(JSON or YAML, a few keys over the command's defaults); declared once for the four commands,
options given on the command line over a ``--config`` file's."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from posevox.cli import inference_opts
from posevox.cli.main import build_parser
from posevox.errors import ConfigError, InputError
from posevox.runs.config import LevelConfig
from posevox.runtime.config import (
    BACKENDS,
    LEVEL_CHOICES,
    LIVE_DEFAULTS,
    InferenceConfig,
    read_inference_config,
)
from posevox.runtime.level_reuse import LevelReuse
from posevox.runtime.refine import RefineConfig


def test_a_bad_option_is_refused_by_name() -> None:
    for kw, what in (({"backend": "tensorrt"}, "backend"), ({"stage1_peaks": 0}, "stage1_peaks"),
                     ({"stage1_peaks": 17}, "stage1_peaks"), ({"level": "maybe"}, "level"),
                     ({"min_confidence": 1.5}, "min_confidence")):
        with pytest.raises(ConfigError, match=what):
            InferenceConfig(**kw)


def test_the_level_by_name_is_the_runs_switched() -> None:
    run = LevelConfig(band_m=0.05, widen=False)
    assert InferenceConfig().level_of(run) is run
    assert InferenceConfig(level="off").level_of(run) == replace(run, enabled=False)
    assert InferenceConfig(level="on").level_of(replace(run, enabled=False)) == run
    own = LevelConfig(enabled=False)
    assert InferenceConfig(level=own).level_of(run) is own


def test_written_beside_an_output_and_read_back(tmp_path: Path) -> None:
    cfg = InferenceConfig(backend="onnx", stage1_peaks=5, refine=True,
                          refinement=RefineConfig(max_shift_m=0.02), check_turn=True,
                          level=LevelConfig(band_m=0.05), level_reuse=LevelReuse(every=7),
                          min_confidence=0.4, ray_cut=True)
    path = cfg.save_beside(tmp_path / "answers.jsonl")
    assert path == tmp_path / "answers.inference.json"
    assert read_inference_config(path) == cfg
    # the YAML of the same, and evaluate's JSON with the options under "inference"
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg.to_json()))
    assert read_inference_config(tmp_path / "c.yaml") == cfg
    (tmp_path / "eval.json").write_text(json.dumps({"n": 3, "inference": cfg.to_json()}))
    assert read_inference_config(tmp_path / "eval.json") == cfg


def test_a_file_of_a_few_options_keeps_the_rest_of_its_base(tmp_path: Path) -> None:
    f = tmp_path / "few.yaml"
    f.write_text("stage1_peaks: 2\nrefinement: {max_shift_m: 0.01}\n")
    got = read_inference_config(f, LIVE_DEFAULTS)
    assert got.stage1_peaks == 2 and got.refinement == RefineConfig(max_shift_m=0.01)
    assert got.rule_out and got.level_reuse == LIVE_DEFAULTS.level_reuse  # the live defaults
    assert read_inference_config(f).rule_out is False
    for text, what in (("stage1_peaks: two\n", "stage1_peaks"), ("peaks: 2\n", "unknown"),
                       ("[1, 2]\n", "expected an object"), ("a: [\n", "not valid YAML")):
        f.write_text(text)
        with pytest.raises(InputError, match=what) as err:
            read_inference_config(f)
        assert str(f) in str(err.value)


def test_the_cli_declares_the_runtimes_choices() -> None:
    # copied there so that the CLI starts without torch
    assert inference_opts.BACKENDS == BACKENDS
    assert inference_opts.LEVEL_CHOICES == LEVEL_CHOICES


def _config(argv: list[str], live: bool) -> InferenceConfig:
    args = build_parser().parse_args(argv)
    cfg = inference_opts.inference_config(args, live=live)
    assert isinstance(cfg, InferenceConfig)
    return cfg


def test_every_command_takes_the_same_options_the_given_ones_over_the_file(
        tmp_path: Path) -> None:
    InferenceConfig(stage1_peaks=2, refine=True, check_turn=True, backend="torch").save_beside(
        tmp_path / "mine.jsonl")
    f = tmp_path / "mine.inference.json"
    heads = {"predict": ["predict", "RUN", "x.ply"], "evaluate": ["evaluate", "RUN", "DATA"],
             "run": ["run", "RUN", "--source", "S"],
             "ros-node": ["ros-node", "RUN", "--topic", "/t", "--calib", "c.yaml"]}
    for cmd, head in heads.items():
        live = cmd in ("run", "ros-node")
        assert _config(head, live) == (LIVE_DEFAULTS if live else InferenceConfig())
        got = _config([*head, "--config", str(f), "--peaks", "4", "--no-refine",
                       "--level-refit", "5", "--level", "off", "--all-stages"], live)
        assert (got.stage1_peaks, got.refine, got.check_turn, got.backend) == (4, False, True,
                                                                              "torch")
        assert got.level == "off" and got.rule_out is False
        assert got.level_reuse is not None and got.level_reuse.every == 5
        assert _config([*head, "--level-refit", "1"], live).level_reuse is None
