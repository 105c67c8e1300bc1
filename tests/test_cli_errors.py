"""User errors on the command line: one line naming the command, a non-zero exit, no traceback, and an
output place that cannot be written is refused before the work starts."""

import subprocess
import sys

import pytest

from precrash_cli.main import main


@pytest.mark.parametrize("argv, match", [
    (["eval-tracker", "--data", "/etc/hostname"], "precrash eval-tracker: /etc/hostname: not a readable HDF5"),
    (["evaluate", "--episodes", "2", "--out", "{tmp}"], "precrash evaluate: --out .* is a directory"),
    (["evaluate", "--episodes", "2", "--out", "/proc/none/x.json"], "precrash evaluate: --out /proc/none/x.json: cannot write"),
    (["compare", "--policies", "ttc", "--markdown", "{tmp}"], "precrash compare: --markdown .* is a directory"),
    (["eval-tracker", "--data", "/etc/hostname", "--json", "{tmp}"], "precrash eval-tracker: --json .* is a directory"),
])
def test_user_errors_are_one_line(argv, match, tmp_path):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    with pytest.raises(SystemExit, match=match) as err:
        main(argv)
    assert "\n" not in str(err.value.code)


def test_the_output_is_checked_before_any_episode_runs(tmp_path, capsys):
    with pytest.raises(SystemExit, match="is a directory"):
        main(["evaluate", "--episodes", "1000", "--out", str(tmp_path)])
    assert "episodes" not in capsys.readouterr().out  # no summary: nothing ran
    assert list(tmp_path.iterdir()) == []  # and no probe left behind


def test_the_process_exits_non_zero_without_a_traceback():
    done = subprocess.run([sys.executable, "-m", "precrash_cli.main", "eval-tracker", "--data", "/etc/hostname"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    assert "Traceback" not in done.stderr and done.stderr.strip().startswith("precrash eval-tracker:")
