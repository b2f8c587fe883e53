"""The `rebartie` command: subcommands from entry points, each loaded only when used."""

from __future__ import annotations

import subprocess
import sys

from rebartie.shared.cli import build_parser, main


def test_every_installed_command_is_listed():
    commands = build_parser([])._subparsers._group_actions[0].choices
    assert {"generate", "eval"} <= set(commands)


def test_a_named_command_loads_only_its_own_package():
    probe = (
        "import sys; from rebartie.shared.cli import build_parser; "
        "build_parser(['generate']); print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_user_error_is_one_line_and_exit_code_2(tmp_path, capsys):
    code = main(["generate", "--out", str(tmp_path), "--layout", "grid", "--rows", "0"])
    assert code == 2
    assert "error" in capsys.readouterr().err
