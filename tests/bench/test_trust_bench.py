"""bench/trust.py on tiny data: the real frames and lab test samples of a one-epoch run of
bench/real_frames.py's tiny case, each answer scored before and after the shape's say, and the
reliability table."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_real_frames import tiny  # noqa: F401  (the fixture: two lab-made "real" frames)

import real_frames as rf
import trust as tb


def test_eval_scores_every_answer_before_and_after(tiny: Path,  # noqa: F811
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    work = tiny / "trust_work"
    args = ["--work", str(work), "--frames", str(tiny / "frames"), "--scans",
            str(tiny / "scans"), "--n", "16", "--epochs", "1"]
    assert rf.main(["train", *args]) == 0
    out = work / "trust.json"
    assert tb.main(["eval", "--work", str(work), "--frames", str(tiny / "frames"),
                    "--runs", "baseline", "nothing_here", "--lab-n", "3",
                    "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    real = [r for r in rep["rows"] if r["source"] == "real"]
    lab = [r for r in rep["rows"] if r["source"] == "lab"]
    assert len(real) == 2 and 1 <= len(lab) <= 3
    for r in rep["rows"]:
        assert r["run"] == "baseline" and 0.0 <= r["confidence"] <= 1.0
        assert r["right"] is not r["wrong"] or not r["right"]  # never both
        # after: the larger of the nets' part and the shape's; before: the nets' alone
        assert r["confidence"] >= r["nets"] - 1e-6
        assert r["trusted_before"] == (r["err_xy_cm"] is not None and r["nets"] >= r["threshold"])
    rel = {(e["source"], e["run"]): e for e in rep["reliability"]}
    assert rel[("real", "baseline")]["n"] == 2
    for e in rel.values():
        for when in ("before", "after"):
            w = e[when]
            assert w["trusted_right"] + w["trusted_wrong"] <= w["trusted"] <= e["n"]
        assert e["after"]["trusted"] >= e["before"]["trusted"]  # the shape only adds trust
    printed = capsys.readouterr().out
    assert "| real | baseline | 2 |" in printed and "s_box s_000001" in printed
    assert tb.main(["table", str(out)]) == 0
    assert tb.main(["eval", "--work", str(work), "--frames", str(tiny / "frames"),
                    "--runs", "nothing_here", "--out", str(work / "none.json")]) == 2
    # a shape trust an older posevox fitted on other features: the run still answers (on
    # the networks' confidence, said once) and posevox trust fits it again
    from posevox.runs import RunFolder
    from posevox.runtime import Estimator
    from posevox.training.trust import trust_run

    run = work / "runs" / "baseline" / rep["rows"][0]["case"]
    stats = json.loads((run / "stats.json").read_text())
    stats["trust"]["model"]["features"][0] = "supported_before_stop_36"
    (run / "stats.json").write_text(json.dumps(stats))
    with pytest.warns(UserWarning, match="unknown features.*networks' confidence alone"):
        assert Estimator.load(run).shape_trust is None
    trust_run(run, max_scenes=4)
    assert RunFolder.open(run).stats["trust"]["model"]["features"][0] == "fit_mm"


def test_several_objects_answer_in_one_run_pass(tiny: Path,  # noqa: F811
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """bench/real_frames.py several: two objects of each frame (here the box twice, under two
    names, one run each) answered together in one posevox run pass and each alone."""
    import shutil

    work = tiny / "trust_work"
    args = ["--work", str(work), "--frames", str(tiny / "frames"), "--scans",
            str(tiny / "scans"), "--n", "16", "--epochs", "1"]
    assert rf.main(["train", *args]) == 0  # made once: the other test's run where it ran
    frames = tiny / "frames_two"
    if not frames.exists():
        shutil.copytree(tiny / "frames", frames)
        for f in frames.iterdir():
            d = json.loads((f / "gt_box.json").read_text())
            (f / "gt_box2.json").write_text(json.dumps({**d, "object": "box2"}))
        (work / "runs" / "baseline" / "s_box2").symlink_to(work / "runs" / "baseline" / "s_box")
    out = work / "several.json"
    assert rf.main(["several", "--work", str(work), "--frames", str(frames), "--runs",
                    "baseline", "--refine", "--repeats", "2", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert {(r["frame"], r["object"], r["mode"]) for r in rows} == {
        (f, o, m) for f in ("s_000001", "s_000002") for o in ("box", "box2")
        for m in ("together", "alone")}
    for r in rows:
        assert r["frames"] == 2 and r["own_ms"] > 0 and r["ms"]["total"] >= r["own_ms"]
        twin = next(q for q in rows if (q["frame"], q["object"]) == (r["frame"], r["object"])
                    and q["mode"] != r["mode"])
        assert r["err_xy_cm"] == twin["err_xy_cm"]  # the other object changes no answer
    assert "| s_000001 | box2 |" in capsys.readouterr().out
    assert rf.main(["several", "--work", str(work), "--frames", str(frames), "--runs",
                    "nothing_here"]) == 2
