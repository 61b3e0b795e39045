"""Progress that suits where it goes: on a non-terminal no carriage returns, one line per stage at most."""

from __future__ import annotations

import io
import sys

import pytest

from mcm_ldm_core.progress import LineProgress, progress_bar


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_non_terminal_gets_one_line_when_the_stage_ends(monkeypatch, capsys) -> None:
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    items = list(progress_bar(range(5), total=5, desc="converting clips", unit="clip"))
    assert items == list(range(5))
    with progress_bar(total=3, desc="eval pairs", unit="pair") as bar:
        for _ in range(3):
            bar.update(1)
        bar.set_postfix(loss="0.1")
    text = sys.stderr.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 2 and lines[0].startswith("converting clips: 5 clips in ")
    assert lines[1].startswith("eval pairs: 3 pairs in ") and lines[1].endswith(", loss=0.1")


@pytest.mark.parametrize(("disable", "summary"), [(True, True), (False, False)])
def test_disabled_or_summary_off_prints_nothing(monkeypatch, disable: bool, summary: bool) -> None:
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    with progress_bar(desc="ldm", unit="step", disable=disable, summary=summary) as bar:
        bar.update(10)
    assert sys.stderr.getvalue() == ""


def test_a_terminal_gets_the_live_bar(monkeypatch) -> None:
    monkeypatch.setattr(sys, "stderr", FakeTerminal())
    bar = progress_bar(total=2, desc="preview", unit="frame")
    assert not isinstance(bar, LineProgress)
    bar.update(2)
    bar.close()
    assert "preview" in sys.stderr.getvalue()
