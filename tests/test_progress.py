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
