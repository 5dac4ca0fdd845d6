"""Running the `finhil` command in-process for tests (no subprocess: fast, and the exit status
and both output streams come back as the console script would give them). The one CLI runner
of the test suite."""

from __future__ import annotations

import contextlib
import io

import pytest

from finhil.tools.cli import main


def run_main(argv: list[str]) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of `finhil ARGV`; argparse errors exit through SystemExit,
    exactly as the console script would."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return code, out.getvalue(), err.getvalue()


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """`run_main` for a test that also reads what was printed outside the command (capsys)."""
    code, out, err = run_main(argv)
    got_out, got_err = capsys.readouterr()
    return code, got_out + out, got_err + err

