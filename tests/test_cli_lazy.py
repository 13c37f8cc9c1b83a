"""`dcl-hil COMMAND` imports only COMMAND's module: `dcl-hil run` once loaded every command's
drivers, links and checks (conformance, Zenoh, the serve targets) before its first trial."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys

import pytest

from dcl_hil.cli import COMMAND_MODULES, build_parser, main


def _help(parser, argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        parser.parse_args(argv)
    return out.getvalue()


@pytest.mark.parametrize("command", [*COMMAND_MODULES, "serve"])
def test_a_command_parsed_alone_reads_as_in_the_whole_parser(command: str) -> None:
    """Each name in COMMAND_MODULES is the sub-command its module registers, with the same help."""
    alone = build_parser(command)
    assert _help(alone, [command, "--help"]) == _help(build_parser(), [command, "--help"])


def test_top_level_help_and_wrong_names_still_list_every_command(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["--help"])
    listing = capsys.readouterr().out
    assert all(name in listing for name in [*COMMAND_MODULES, "serve"]), listing
    with pytest.raises(SystemExit) as exc:
        main(["rn"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'rn'" in err and "conformance" in err, err


def test_the_run_command_loads_no_other_command() -> None:
    code = (
        "import sys\n"
        "from dcl_hil.cli import main\n"
        "try:\n"
        "    main(['run', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "mods = ('dcl_hil.conformance', 'dcl_hil.link.zenoh_link', 'dcl_hil.commands._serving',"
        " 'dcl_hil.commands.sweep', 'zenoh')\n"
        "print(sorted(m for m in mods if m in sys.modules), file=sys.stderr)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stderr.strip() == "[]"
