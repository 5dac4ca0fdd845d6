"""Running the `finhil` command in-process for tests (no subprocess: fast, and the exit status
and both output streams come back as the console script would give them)."""

from __future__ import annotations

import pytest

from finhil.tools.cli import main


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of `finhil ARGV`; argparse errors exit through SystemExit,
    exactly as the console script would."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err
