import subprocess
import sys

from smallobstacle.cli import COMMANDS, main


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_console_script_reports_version():
    r = subprocess.run([sys.executable, "-m", "smallobstacle.cli", "--version"],
                       capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "smallobstacle 0.1.0"
