"""Progress bars into a log file: a few whole lines, not a carriage-return flood."""

from __future__ import annotations

import io

from posevox.progress import tqdm


def test_a_bar_into_a_log_writes_few_whole_lines() -> None:
    log = io.StringIO()
    for _ in tqdm(range(20000), file=log, desc="work"):
        pass
    text = log.getvalue()
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    # the first and the last state at most (30 s between updates), each a whole line
    assert 1 <= len(lines) <= 3 and lines[-1].startswith("work: 100%")
    cleared = io.StringIO()
    with tqdm(total=3, file=cleared, leave=False) as bar:
        bar.update(3)
    assert all(line.strip() for line in cleared.getvalue().splitlines())


def test_a_running_loss_per_batch_adds_no_line_to_a_log() -> None:
    log = io.StringIO()
    with tqdm(total=500, file=log, desc="epoch") as bar:
        for k in range(500):
            bar.update(1)
            bar.set_postfix(loss=f"{1.0 / (k + 1):.4f}")  # what training does per batch
            bar.set_description(f"epoch {k % 3}")
    lines = log.getvalue().splitlines()
    assert 1 <= len(lines) <= 3, lines
    assert "100%" in lines[-1] and "loss=0.0020" in lines[-1]
