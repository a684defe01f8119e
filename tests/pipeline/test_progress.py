"""Progress output: bars on a terminal, one line per job in a log."""

from __future__ import annotations

import subprocess
import sys

from pipeline.progress import LineProgress, interactive, progress_bar


def test_in_a_log_a_job_is_one_line_and_a_nested_job_is_none(capsys) -> None:
    assert not interactive()  # pytest captures both streams: not terminals
    with progress_bar(total=3, desc="baselines", unit="fits") as bar:
        assert isinstance(bar, LineProgress)
        for _ in range(3):
            bar.update()
        bar.set_postfix(F="1.0")  # ignored
    inner = progress_bar(total=40, desc="loso-twin-s1/force_n", nested=True)
    inner.update(40)
    inner.close()
    progress_bar(total=2, desc="off", disable=True).close()
    out = capsys.readouterr()
    lines = out.out.splitlines()
    assert len(lines) == 1 and lines[0].startswith("baselines: 3/3 fits in ")
    assert "\r" not in out.out and out.err == ""


def test_the_environment_forces_bars_or_lines(monkeypatch) -> None:
    monkeypatch.setenv("FIBERCAL_PROGRESS", "bars")
    assert interactive()
    monkeypatch.setenv("FIBERCAL_PROGRESS", "lines")
    assert not interactive()


def test_a_worker_process_piped_to_a_file_draws_no_bar(tmp_path, monkeypatch) -> None:
    """What make all's workers see with stdout and stderr redirected."""
    code = (
        "from pipeline.progress import progress_bar\n"
        "b = progress_bar(total=5, desc='markers', unit='frame')\n"
        "[b.update() for _ in range(5)]\n"
        "b.close()\n"
    )
    monkeypatch.delenv("FIBERCAL_PROGRESS", raising=False)
    log = tmp_path / "log"
    with log.open("w") as fh:
        subprocess.run(
            [sys.executable, "-c", code], stdout=fh, stderr=subprocess.STDOUT, check=True
        )
    text = log.read_text()
    assert "\r" not in text and text.splitlines() == [text.splitlines()[0]]
    assert text.startswith("markers: 5/5 frame in ")
