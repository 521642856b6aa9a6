"""The progress helpers: an elapsed-time line (redrawn on a terminal, a start and an end line
elsewhere), a bar over passes, and silence when verbose is off."""

import io
import time

import pytest

from motojax import _progress
from motojax._progress import passes, progress


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_not_a_terminal_writes_a_start_and_an_end_line():
    out = io.StringIO()
    with progress("compiling", stream=out, interval=0.01) as p:
        time.sleep(0.05)
    lines = out.getvalue().splitlines()
    assert lines[0] == "compiling..."
    assert lines[1].startswith("compiling: done (") and lines[1].endswith(" s)")
    assert len(lines) == 2 and "\r" not in out.getvalue()
    assert p.seconds >= 0.05


def test_terminal_line_is_redrawn_with_the_elapsed_seconds():
    out = Tty()
    with progress("compiling", stream=out, interval=0.01):
        time.sleep(0.1)
    text = out.getvalue()
    assert text.startswith("compiling...")
    assert text.count("\rcompiling... ") >= 3  # ticks, then the end
    assert text.endswith(" s)\n") and "done (" in text.rsplit("\r", 1)[1]


def test_a_failure_is_reported_and_raised():
    out = io.StringIO()
    with pytest.raises(KeyError), progress("loading", stream=out):
        raise KeyError("x")
    assert out.getvalue().splitlines()[-1].startswith("loading: failed (")
    assert _progress._ACTIVE == []


def test_quiet_writes_nothing_and_still_times():
    out = Tty()
    with progress("compiling", verbose=False, stream=out) as p:
        time.sleep(0.02)
    assert out.getvalue() == "" and p.seconds >= 0.02
    assert list(passes(range(3), "passes", verbose=False, stream=out)) == [0, 1, 2]
    assert out.getvalue() == ""


def test_passes_draws_a_bar_and_yields_every_item():
    out = io.StringIO()
    assert list(passes(range(4), "solve_batch", stream=out)) == [0, 1, 2, 3]
    text = out.getvalue()
    assert "solve_batch" in text and "4/4" in text
    assert _progress._ACTIVE == []


def test_nested_lines_do_not_overwrite_each_other():
    out = Tty()
    with progress("outer", stream=out, interval=0.01):
        time.sleep(0.03)
        with progress("inner", stream=out, interval=0.01):
            time.sleep(0.03)
        for _ in passes(range(2), "bar", stream=out):
            time.sleep(0.02)
        time.sleep(0.03)
    lines = out.getvalue().split("\n")
    # every physical line holds one message's redraws only
    for line in lines:
        assert sum(name in line for name in ("outer", "inner", "bar")) <= 1, line
    assert any("inner... done" in line for line in lines)
    assert lines[-2].rsplit("\r", 1)[-1].startswith("outer... done")
    assert _progress._ACTIVE == []
