import logging

from scrpriors import progress as progress_module
from scrpriors.progress import LoggedProgress, progress, track


def test_a_loop_writing_to_a_file_logs_its_progress(caplog, monkeypatch):
    """Without a terminal (pytest captures stderr) long loops log lines instead of a bar."""
    monkeypatch.setattr(progress_module, "LOG_EVERY_SECONDS", 0.0)
    caplog.set_level(logging.INFO, logger="scrpriors.progress")
    bar = progress(300, "round 2", "it", initial=100)
    assert isinstance(bar, LoggedProgress)
    for _ in range(200):
        bar.update()
    bar.set_postfix(loss="3.25", inliers="0.71")
    bar.update(0)
    bar.close()
    messages = [r.getMessage() for r in caplog.records]
    assert messages[0].startswith("round 2: 101/300 it (") and len(messages) == 202
    last = messages[-1]
    assert last.startswith("round 2: 300/300 it (") and last.endswith("it/s, loss 3.25, inliers 0.71)")


def test_track_reports_once_at_the_end_when_the_loop_is_quick(caplog):
    caplog.set_level(logging.INFO, logger="scrpriors.progress")
    assert list(track(["a", "b", "c"], "register", "img")) == ["a", "b", "c"]
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 1 and messages[0].startswith("register: 3/3 img")
