"""Running the command line in process, for the CLI tests."""

from __future__ import annotations

from app.cli import main


def run(capsys, *argv):
    """``airgait ARGV...`` in this process: (exit status, stdout, stderr). Arguments may be paths;
    argparse's own refusals exit (SystemExit), the command's return their status."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exit_:
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err
