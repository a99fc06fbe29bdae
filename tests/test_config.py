"""Config round trips and atomic writes."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from posevox._io import atomic_path, atomic_write_text
from posevox.config import config_from_dict, config_to_dict, load_config, save_config
from posevox.errors import ConfigError
from posevox.workspace import Workspace


@dataclasses.dataclass(frozen=True)
class Inner:
    size_m: tuple[float, float, float] = (0.3, 0.3, 0.4)
    name: str = "crop"


@dataclasses.dataclass(frozen=True)
class Outer:
    inner: Inner = Inner()
    workspace: Workspace = Workspace()
    epochs: int = 10
    lr: float = 1e-3
    device: str | None = None
    flags: tuple[bool, ...] = (True, False)


def test_round_trip_through_a_file(tmp_path: Path) -> None:
    cfg = Outer(inner=Inner(size_m=(0.15, 0.15, 0.2)), epochs=3, device="cpu")
    save_config(cfg, tmp_path / "config.json")
    assert load_config(Outer, tmp_path / "config.json") == cfg


def test_missing_keys_take_defaults_and_unknown_keys_are_refused() -> None:
    assert config_from_dict(Outer, {"epochs": 5}) == Outer(epochs=5)
    with pytest.raises(ConfigError, match="unknown"):
        config_from_dict(Outer, {"epochz": 5})
    with pytest.raises(ConfigError, match="integer"):
        config_from_dict(Outer, {"epochs": "five"})
    with pytest.raises(ConfigError, match="max_m must exceed"):
        config_from_dict(Outer, {"workspace": {"min_m": [0, 0, 0], "max_m": [0, 1, 1]}})


def test_to_dict_is_json_ready() -> None:
    d = config_to_dict(Outer())
    assert d["inner"]["size_m"] == [0.3, 0.3, 0.4]
    assert d["flags"] == [True, False]


def test_load_names_the_file(tmp_path: Path) -> None:
    p = tmp_path / "config.json"
    p.write_text("{not json")
    with pytest.raises(ConfigError, match=str(p)):
        load_config(Outer, p)
    with pytest.raises(ConfigError, match="missing"):
        load_config(Outer, tmp_path / "absent.json")


def test_atomic_write_leaves_old_content_on_failure(tmp_path: Path) -> None:
    p = tmp_path / "labels.csv"
    atomic_write_text(p, "old")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert p.read_text() == "old"
    assert [f.name for f in tmp_path.iterdir()] == ["labels.csv"]


def test_atomic_write_gives_ordinary_permissions(tmp_path: Path) -> None:
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    atomic = tmp_path / "atomic.txt"
    atomic_write_text(atomic, "x")
    assert atomic.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777


def test_a_bad_field_of_a_run_config_is_named_once(tmp_path: Path) -> None:
    from posevox.runs.config import TrainConfig

    p = tmp_path / "config.json"
    base = config_to_dict(TrainConfig())
    cases = [
        (("stage1", "lr"), -1.0, "stage1.lr must be positive, got -1.0"),
        (("stage2", "epochs"), 0, "stage2.epochs must be >= 1, got 0"),
        (("augment", "dropout_max"), 3.0, "augment.dropout_max must be in [0, 1), got 3.0"),
        (("stage1", "lr"), "x", "stage1.lr: expected a number, got 'x'"),
        (("seed",), -3, "seed must be >= 0, got -3"),
    ]
    for keys, value, expect in cases:
        data = json.loads(json.dumps(base))
        node = data
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
        p.write_text(json.dumps(data))
        with pytest.raises(ConfigError) as err:
            load_config(TrainConfig, p)
        msg = str(err.value)
        assert msg.startswith(f"{p}: ") and expect in msg, msg
        assert msg.count(str(p)) == 1 and "Config(" not in msg  # no dump of a whole config
    p.write_text("{broken")
    with pytest.raises(ConfigError) as err:
        load_config(TrainConfig, p)
    assert str(err.value).count(str(p)) == 1


def test_the_real_preset_is_fast_with_the_real_camera_augmentations() -> None:
    """Issue 16: ``--preset real`` trains the fast nets with what a real camera does to an
    object (docs/sim-to-real.md); every other field is the fast preset's."""
    from dataclasses import replace

    from posevox.training.config import REAL_AUGMENT, preset_config

    real, fast = preset_config("real", seed=3), preset_config("fast", seed=3)
    assert real.preset == "real" and real.augment == REAL_AUGMENT
    assert REAL_AUGMENT.object_scale > 0 and REAL_AUGMENT.occluder_prob > 0
    assert replace(real, preset="fast", augment=fast.augment) == fast
