"""``gridkit app``: a bad source is one line and exit 2; Ctrl-C stops the server cleanly."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from gridkit.app import app_notebook, check_source
from gridkit.errors import CaseError, GridkitError

ROOT = Path(__file__).resolve().parents[1]


def test_a_built_in_surface_and_a_case_file_are_sources():
    assert check_source("stadium") == ("builtin", "stadium")
    case = ROOT / "case_studies" / "stadium" / "stadium.toml"
    assert check_source(case) == ("case", str(case.resolve()))


@pytest.mark.parametrize(("source", "message"), [
    ("no_such_roof", "'no_such_roof' is neither a built-in surface (british_museum, crescent,"),
    ("pyproject.toml", "pyproject.toml: build-system: unknown key"),
])
def test_a_bad_source_is_one_line_and_exit_2_before_any_server(source, message):
    done = subprocess.run([sys.executable, "-m", "gridkit.cli", "app", source, "--no-browser"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 2
    assert done.stdout == ""
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("gridkit: error: ")
    assert message in done.stderr
    with pytest.raises(CaseError):
        check_source(source)


def test_the_app_notebook_shows_the_designer_of_the_source(tmp_path):
    book = app_notebook("case", "/cases/roof.toml", tmp_path)
    (cell,) = book["cells"]
    assert cell["source"].endswith(
        f"Designer(load_case('/cases/roof.toml'), export_path="
        f"{str(tmp_path.resolve() / 'design.json')!r})")
    json.dumps(book)
    with pytest.raises(GridkitError, match="kind must be"):
        app_notebook("url", "x", tmp_path)


def test_a_taken_port_is_one_line():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run([sys.executable, "-m", "gridkit.cli", "app", "round_hole",
                               "--port", str(port), "--no-browser"],
                              capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr == (f"gridkit: error: port {port} on 127.0.0.1 is in use; give another "
                           "with --port\n")


def test_ctrl_c_stops_the_server_and_exits_0(tmp_path):
    pytest.importorskip("voila")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    app = subprocess.Popen([sys.executable, "-m", "gridkit.cli", "app", "relaxation_example",
                            "--port", str(port), "--no-browser"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        line = app.stdout.readline()
        assert line == (f"gridkit: the designer of relaxation_example is at "
                        f"http://127.0.0.1:{port}/ (Ctrl-C stops it)\n")
        app.send_signal(signal.SIGINT)
        code = app.wait(timeout=60)
    finally:
        if app.poll() is None:
            app.kill()
    assert code == 0
    assert app.stderr.read().strip().splitlines()[-1] == "gridkit: app stopped"
    with socket.socket() as again:   # the server is gone: nothing listens on its port
        again.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        again.bind(("127.0.0.1", port))
