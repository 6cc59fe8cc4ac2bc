"""Progress without a terminal: a line in the run's log every few seconds of a long loop."""

from __future__ import annotations

import logging
import re

from pipeline.execution import progress
from pipeline.execution.progress import Progress
from pipeline.run import run


def test_a_loop_without_a_bar_logs_its_progress(monkeypatch, caplog):
    monkeypatch.setattr(progress, "LOG_EVERY_S", 0.0)
    with caplog.at_level(logging.INFO, logger="pipeline"), Progress(4, "work", False, "item") as p:
        for _ in range(4):
            p.update(1)
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("progress")]
    assert len(lines) == 3  # after items 1-3 (the last one is the stage's own log line)
    assert re.fullmatch(r"progress work: 2/4 items \(50 %\), \d+ s, about \d+ s left", lines[1])


def test_a_bar_on_a_terminal_logs_nothing(monkeypatch, caplog):
    monkeypatch.setattr(progress, "LOG_EVERY_S", 0.0)
    with caplog.at_level(logging.INFO, logger="pipeline"), Progress(3, "work", True) as p:
        p.update(2)
    assert not [r for r in caplog.records if r.getMessage().startswith("progress")]


def test_a_run_into_a_log_file_says_how_far_its_maps_are(make_cfg, tmp_path, monkeypatch,
                                                         caplog):
    monkeypatch.setattr(progress, "LOG_EVERY_S", 0.0)
    with caplog.at_level(logging.INFO, logger="pipeline"):
        run(make_cfg("model=slip", "grid=40", "transition.chunk_points=200",
                     "robust.eta=[0]"), out_dir=tmp_path / "run")
    lines = [r.getMessage() for r in caplog.records
             if r.getMessage().startswith("progress transition")]
    assert len(lines) >= 5 and "chunks (" in lines[0]
