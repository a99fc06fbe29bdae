"""``posevox run``: a source through a :class:`~posevox.runtime.chain.Chain` into sinks
(:func:`run_source`); ``posevox predict``: the frames a user names through the same chain
(:func:`answer_frames`).

Frames are read one ahead in a background thread (:func:`posevox.sensing.sources.prefetch`), so
that replaying a recording is limited by whichever is slower, reading or the chain, not by their
sum. Ctrl-C stops after the frame in flight, with every line written intact and a recording
closed properly (a second Ctrl-C stops at once).
"""

from __future__ import annotations

import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Any, TextIO

from posevox.runtime.chain import Answer, Chain
from posevox.runtime.inputs import InputFrame, camera_T_c2b
from posevox.runtime.sinks import Sink
from posevox.sensing.recovery import lost_clouds
from posevox.sensing.sources import Source, SourceFrame, prefetch

__all__ = ["RunSummary", "answer_frames", "print_summary", "run_source"]


@dataclass
class RunSummary:
    """What a run went through.

    Attributes:
        frames: frames read; answers: answers written (frames x runs).
        skipped: per run, answers skipped (with why, the first few of each reason counted).
        reasons: per run, skip reasons and their counts.
        seconds: wall time from the first frame to the last.
        interrupted: the run was ended by Ctrl-C.
        notes: what the source worked around (a half-written file read to its cut, a
            damaged chunk skipped).
        lost: frames (clouds) known lost in damaged parts of the source.
        damaged: a part of the source could not be read (``posevox run`` then exits with 2).
    """

    frames: int = 0
    answers: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    reasons: dict[str, dict[str, int]] = field(default_factory=dict)
    seconds: float = 0.0
    interrupted: bool = False
    notes: list[str] = field(default_factory=list)
    lost: int = 0
    damaged: bool = False

    @property
    def frames_per_s(self) -> float:
        """Frames per second over the run."""
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "frames": self.frames,
            "answers": self.answers,
            "skipped": self.skipped,
            "reasons": self.reasons,
            "seconds": round(self.seconds, 3),
            "frames_per_s": round(self.frames_per_s, 2),
            "interrupted": self.interrupted,
            "notes": self.notes,
            "lost": self.lost,
            "damaged": self.damaged,
        }


def _reason_key(text: str) -> str:
    """A skip reason without its numbers, so that like reasons count together: "low confidence
    (below 0.50)" keeps the run's threshold (one per run) and drops the frame's confidence."""
    low = re.match(r"low confidence [\d.]+ < ([\d.]+)", text)
    if low:
        return f"low confidence (below {low.group(1)})"
    head = text.split(":")[0] if "low confidence" in text else text
    return "".join("#" if c.isdigit() else c for c in head)[:120]


class _StopFlag:
    """SIGINT sets the flag (stop after this frame); a second SIGINT raises KeyboardInterrupt."""

    def __init__(self) -> None:
        self.stop = False
        self._old: Any = None

    def __enter__(self) -> _StopFlag:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.stop:
            raise KeyboardInterrupt
        self.stop = True

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def run_source(
    chain: Chain,
    source: Source,
    sinks: Sequence[Sink],
    *,
    max_frames: int | None = None,
    prefetch_depth: int = 2,
    on_frame: Callable[[SourceFrame, list[Answer]], None] | None = None,
    progress: TextIO | None = None,
    progress_every_s: float = 5.0,
) -> RunSummary:
    """Run every frame of ``source`` through ``chain`` into ``sinks``; never stops on a frame.

    Args:
        chain: the runs and the camera pose (where it has none, the source's own:
            :func:`~posevox.runtime.inputs.camera_T_c2b`).
        source: the frames.
        sinks: where each frame's answers go (written and flushed frame by frame).
        max_frames: stop after this many frames.
        prefetch_depth: frames read ahead in a thread (0: read in turn).
        on_frame: called with each frame and its answers (after the sinks).
        progress: where a one-line progress report goes every ``progress_every_s`` (None: none).

    Returns:
        A :class:`RunSummary`; the sinks are closed.
    """
    summary = RunSummary(skipped=dict.fromkeys(chain.names, 0),
                         reasons={n: {} for n in chain.names})
    T = camera_T_c2b(chain.T_c2b, source=source.T_c2b)
    frames = iter(source) if prefetch_depth <= 0 else prefetch(source, prefetch_depth)
    t_start = time.perf_counter()
    t_report = t_start
    try:
        with _StopFlag() as flag:
            while not flag.stop:
                if max_frames is not None and summary.frames >= max_frames:
                    break
                t0 = time.perf_counter()
                frame = next(frames, None)
                if frame is None:
                    break
                read_ms = (time.perf_counter() - t0) * 1e3
                answers = chain.process(frame, T_c2b=T, read_ms=read_ms)
                for s in sinks:
                    s.write(frame, answers)
                if on_frame is not None:
                    on_frame(frame, answers)
                summary.frames += 1
                summary.answers += len(answers)
                for a in answers:
                    if a.skipped is not None:
                        summary.skipped[a.object] += 1
                        key = _reason_key(a.skipped)
                        r = summary.reasons[a.object]
                        r[key] = r.get(key, 0) + 1
                now = time.perf_counter()
                if progress is not None and now - t_report >= progress_every_s:
                    t_report = now
                    rate = summary.frames / (now - t_start)
                    of = f"/{len(source)}" if len(source) else ""
                    progress.write(
                        f"frame {summary.frames}{of}  {rate:.1f} frames/s  skipped "
                        + ", ".join(f"{k} {v}" for k, v in summary.skipped.items())
                        + "\n"
                    )
                    progress.flush()
            summary.interrupted = flag.stop
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        summary.seconds = time.perf_counter() - t_start
        close = getattr(frames, "close", None)
        if close is not None:
            close()
        errors = []
        for s in sinks:
            try:
                s.close()
            except Exception as err:  # close every sink; report the first failure after
                errors.append(err)
        summary.notes = list(source.notes)
        summary.lost, summary.damaged = source.lost, source.damaged
        source.close()
        if errors:
            raise errors[0]
    return summary


def answer_frames(chain: Chain, frames: Iterable[InputFrame]
                  ) -> Iterator[tuple[InputFrame, list[Answer]]]:
    """Each frame a user named through ``chain``, in turn (what ``posevox predict`` answers):
    the frame and its answers, one per run, in the camera pose
    :func:`~posevox.runtime.inputs.camera_T_c2b` chooses (the chain's, from ``--calib`` or
    ``--dataset``, else the frame's own input's). A frame that cannot be answered (unreadable,
    no camera pose) gets answers without a prediction, ``skipped`` saying why."""
    for f in frames:
        yield f, chain.process(f, T_c2b=camera_T_c2b(chain.T_c2b, source=f.T_c2b))


def print_summary(summary: RunSummary, out: TextIO | None = None) -> None:
    """A short report: frames, rate, skipped per run with the commonest reasons, notes, the
    clouds a damaged recording lost; on ``out`` (None: ``sys.stderr`` as it is at the call)."""
    out = sys.stderr if out is None else out
    head = "interrupted after" if summary.interrupted else "done:"
    out.write(
        f"{head} {summary.frames} frames in {summary.seconds:.1f} s "
        f"({summary.frames_per_s:.1f} frames/s)\n"
    )
    for name, n in summary.skipped.items():
        reasons = sorted(summary.reasons[name].items(), key=lambda kv: -kv[1])[:3]
        why = "; ".join(f"{c} x {r}" for r, c in reasons)
        out.write(f"  {name}: {summary.frames - n} answered, {n} skipped" +
                  (f" ({why})" if why else "") + "\n")
    for note in summary.notes:
        out.write(f"  note: {note}\n")
    if summary.damaged:
        out.write(f"  damaged recording: {lost_clouds(summary.lost)} lost in the parts that "
                  "could not be read\n")
