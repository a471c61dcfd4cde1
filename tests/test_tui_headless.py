"""The headless commands and the core never import Textual; without a terminal the app says what to do.

Each check runs in a fresh interpreter with an import hook that refuses
Textual (and its plot widget), as a machine without it would.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

BLOCK_TEXTUAL = """
import sys

class NoTextual:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("textual", "textual_plotext", "plotext"):
            raise ImportError(f"{name} is blocked in this test")
        return None

sys.meta_path.insert(0, NoTextual())
"""

CHECK_NONE_IMPORTED = """
leaked = sorted(m for m in sys.modules if m.split(".")[0] in ("textual", "textual_plotext", "plotext"))
assert not leaked, leaked
"""


def _python(code: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    script = BLOCK_TEXTUAL + textwrap.dedent(code) + CHECK_NONE_IMPORTED
    return subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        cwd=cwd,
        stdin=subprocess.DEVNULL,
        timeout=100,
    )


@pytest.mark.timeout(60)
def test_the_core_and_every_headless_command_import_without_textual(tmp_path):
    out = _python(
        """
        import contextlib, io
        import importlib, pkgutil
        import labtool
        for info in pkgutil.walk_packages(labtool.__path__, "labtool."):
            if not info.name.startswith(("labtool.tui.", "labtool.__main__")):
                importlib.import_module(info.name)
        from labtool.estimation import estimate_session
        from labtool.cli import COMMAND_MODULES, build_parser, main
        build_parser()  # imports every command module
        for name in COMMAND_MODULES:
            assert f"labtool.commands.{name}" in sys.modules, name
        # The plain parts of the TUI package are core code too: no Textual in them either.
        import labtool.tui.lab, labtool.export.tables, labtool.tui.run_model, labtool.tui.state
        help_text = io.StringIO()
        with contextlib.redirect_stdout(help_text), contextlib.suppress(SystemExit):
            main(["--help"])
        assert "tui" in help_text.getvalue() and "simulate" in help_text.getvalue()
        assert main(["sessions", "."]) == 0
        """,
        tmp_path,
    )
    assert out.returncode == 0, out.stderr


@pytest.mark.timeout(60)
def test_labtool_alone_without_a_terminal_says_what_to_do(tmp_path):
    out = _python(
        """
        from labtool.cli import main
        code = main([])
        assert code == 2, code
        """,
        tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert "labtool: the interactive app needs a terminal; run 'labtool --help'" in out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.timeout(100)
def test_the_demo_without_a_terminal_runs_the_experiment_headless(tmp_path):
    # `make demo` from a script: the same simulated experiment as the app's demo, shortened for the test.
    out = _python(
        """
        import labtool.commands.tui as tui
        tui.DEMO_RUN = tuple(
            {"60": "8", "30": "5"}.get(word, word) for word in tui.DEMO_RUN
        )
        from labtool.cli import main
        sys.exit(main(["tui", "--demo", "--sessions", "demo-sessions"]))
        """,
        tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert "running the simulated demo experiment headless" in out.stderr
    assert "method" in out.stdout and "r_right mm" in out.stdout and "ml" in out.stdout  # the result table
    (folder,) = list((tmp_path / "demo-sessions").iterdir())
    assert folder.name.endswith("-demo")
    from labtool.session.reader import load

    data = load(folder)
    assert data.status == "complete" and data.phase_names == ("identification", "validation")
