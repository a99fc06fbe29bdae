"""How a run answers: every inference option in one frozen, typed config.

:class:`InferenceConfig` is what :meth:`posevox.runtime.Estimator.load` and
:meth:`posevox.runtime.chain.Chain.load` take, what ``posevox predict``, ``evaluate``, ``run``
and ``ros-node`` build from their options (``posevox.cli.inference_opts``, one declaration for
the four), and what ``evaluate`` and ``run --out`` write beside their results, so that an answer
can be reproduced from the folder it sits in: ``--config FILE`` reads one back (JSON or YAML;
options given on the command line override the file's).

The defaults are the library's and ``predict``'s and ``evaluate``'s; the live commands (``run``,
``ros-node``) start from :data:`LIVE_DEFAULTS`, which adds the two levers that change no trusted
answer and save time on a stream: no stage-2 pass where stage 1 already rules out a trusted
answer, and the bench-plane fit reused over the frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from posevox._io import atomic_write_json, parse_yaml, read_text
from posevox.config import config_from_dict, config_to_dict
from posevox.errors import ConfigError
from posevox.runs.config import LevelConfig
from posevox.runtime.level_reuse import LevelReuse
from posevox.runtime.refine import RefineConfig

__all__ = ["BACKENDS", "DEFAULT_STAGE1_PEAKS", "LEVEL_CHOICES", "LIVE_DEFAULTS",
           "InferenceConfig", "read_inference_config"]

BACKENDS = ("auto", "torch", "onnx", "onnx-int8")
"""The nets' backends (:func:`posevox.runtime.backends.load_nets`)."""

DEFAULT_STAGE1_PEAKS = 3
"""Stage-1 candidates that stage 2 checks (bench/sim_to_real.py peaks, docs/sim-to-real.md)."""

LEVEL_CHOICES = ("run", "on", "off")
"""``InferenceConfig.level`` by name: the run's re-levelling as trained, it switched on (with
the run's settings) or off."""


@dataclass(frozen=True)
class InferenceConfig:
    """Every option of how a run answers a frame.

    Attributes:
        backend: the nets' engine, one of :data:`BACKENDS`: ``"torch"`` (the nets rewritten
            for inference), ``"onnx"`` (ONNX Runtime on ``posevox export`` graphs),
            ``"onnx-int8"`` (its INT8 graphs), ``"auto"`` (ONNX Runtime where installed, the
            INT8 graphs where they passed their check, else torch).
        cells: the nets read the grids as their occupied cells where both can (the same
            answers to float rounding, the dense grids never made); False: the dense grids.
        stage1_peaks: stage 1's highest heatmap peaks that stage 2 runs at (1 to 16); the
            answer is the one stage 2 is surest of, weighed by the peak. 1: the paper's chain.
        rule_out: no stage-2 pass where stage 1's peaks hold less than the threshold (no
            answer there can be trusted): such an answer has stage 1's position, no yaw,
            confidence 0 and the reason; every trusted answer is the same as without.
        refine: refine each pose by upright ICP against the run's reference cloud, kept where
            it fits the points the fit did not use better and stays within the gates.
        refinement: the refinement's settings and gates (and the turn check's bounds,
            ``turn_z``, ``turn_ratio``).
        check_turn: check each answer's yaw against the run's reference cloud: where the pose
            turned 180 degrees about the body's centre fits the points clearly better, the yaw
            is not trusted (confidence 0, the turned yaw a candidate); two small ICP fits an
            answer (its cost and what it changes: docs/estimator.md).
        level: the frame's re-levelling: ``"run"`` as the run was trained, ``"on"`` or
            ``"off"`` (the run's settings switched), or settings of its own (a
            :class:`~posevox.runs.config.LevelConfig`).
        level_reuse: reuse the bench-plane fit over the frames of one camera while the plane
            stays where it was (:class:`~posevox.runtime.level_reuse.LevelReuse`: refit at least
            every ``every`` frames); None: every frame fitted afresh.
        min_confidence: the threshold under which an answer is not trusted; None: the run's.
        ray_cut: the live chain reads only the pixels of an organised cloud whose rays can meet
            the workspace (at the chain's own ``T_c2b``; the same points).
        keep_maps: keep what the stages looked at in each prediction (for a viewer).
        verify: with ``refine``, measure each answer's evidence (the shape trust's features,
            :mod:`posevox.runtime.verify`) although the run has no shape trust yet (what
            ``posevox trust`` fits one on); a run with a shape trust measures it anyway.
        shape: with ``refine``, a run's shape trust has its say in the confidence (the
            evidence costs about 10 ms a real Xtion frame, docs/sim-to-real.md); False: the
            networks' confidence alone, and no evidence measured (unless ``verify``).
    """

    backend: str = "auto"
    cells: bool = True
    stage1_peaks: int = DEFAULT_STAGE1_PEAKS
    rule_out: bool = False
    refine: bool = False
    refinement: RefineConfig = field(default_factory=RefineConfig)
    check_turn: bool = False
    level: str | LevelConfig = "run"
    level_reuse: LevelReuse | None = None
    min_confidence: float | None = None
    ray_cut: bool = False
    keep_maps: bool = False
    verify: bool = False
    shape: bool = True

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"inference: backend must be one of {BACKENDS}, got "
                              f"{self.backend!r}")
        peaks = self.stage1_peaks
        if isinstance(peaks, bool) or not isinstance(peaks, int) or not 1 <= peaks <= 16:
            raise ConfigError(f"inference: stage1_peaks must be an integer in [1, 16], got "
                              f"{peaks!r}")
        if isinstance(self.level, str) and self.level not in LEVEL_CHOICES:
            raise ConfigError(f"inference: level must be one of {LEVEL_CHOICES} or level "
                              f"settings, got {self.level!r}")
        c = self.min_confidence
        if c is not None and not 0.0 <= c <= 1.0:
            raise ConfigError(f"inference: min_confidence must be in [0, 1], got {c}")

    def level_of(self, run_level: LevelConfig) -> LevelConfig:
        """The re-levelling for a run trained with ``run_level``."""
        if isinstance(self.level, LevelConfig):
            return self.level
        if self.level == "run":
            return run_level
        return replace(run_level, enabled=self.level == "on")

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (:func:`read_inference_config` reads it back)."""
        return config_to_dict(self)

    def save_beside(self, out: str | Path) -> Path:
        """Write the options beside an output file, ``OUT.EXT`` -> ``OUT.inference.json``
        (atomically; ``--config`` reads it back), and return that path."""
        p = Path(out)
        target = p.with_name(f"{p.stem}.inference.json")
        atomic_write_json(target, self.to_json())
        return target


LIVE_DEFAULTS = InferenceConfig(rule_out=True, level_reuse=LevelReuse(every=30))
"""The live commands' defaults (``posevox run``, ``ros-node``): the rule-out and the reused
bench-plane fit on (see the module docstring)."""


def read_inference_config(path: str | Path, base: InferenceConfig | None = None
                          ) -> InferenceConfig:
    """An :class:`InferenceConfig` from a JSON or YAML file: its keys over ``base`` (default:
    :class:`InferenceConfig`'s defaults), so that a file may hold a few options only. A file
    that ``evaluate`` wrote (its options under ``"inference"``) is read as its options.

    Raises:
        InputError: unreadable, or not JSON / YAML; ConfigError: not an object, an unknown key
            or a bad value (each naming the file and the key).
    """
    p = Path(path)
    data = parse_yaml(read_text(p, "inference config", error=ConfigError), str(p))
    if isinstance(data, dict) and isinstance(data.get("inference"), dict):
        data = data["inference"]
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected an object of inference options")
    start = config_to_dict(base if base is not None else InferenceConfig())
    # a section given in part (refinement: {max_shift_m: 0.02}) keeps the rest of base's
    for key in ("refinement", "level", "level_reuse"):
        if isinstance(data.get(key), dict) and isinstance(start.get(key), dict):
            data = {**data, key: {**start[key], **data[key]}}
    return config_from_dict(InferenceConfig, {**start, **data}, where=str(p))
