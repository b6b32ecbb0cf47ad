"""``gridkit app``: the designer as a standalone web app on localhost, served by Voila.

For people who never open a notebook: ``gridkit app british_museum`` (a built-in surface) or
``gridkit app case_studies/stadium/stadium.toml`` (a case file) checks the case, writes a
one-cell notebook that shows :class:`gridkit.widgets.Designer` of it into a temporary folder,
and serves that notebook with Voila on ``127.0.0.1`` (only this machine can reach it). The page
shows the designer alone, no code; its Export button writes into the folder ``gridkit app`` was
started in. Ctrl-C stops the server and removes the temporary folder.

Voila comes with the ``app`` extra (``pip install "gridkit-shells[app]"``).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from gridkit._extras import require
from gridkit.errors import CaseError, GridkitError

__all__ = ["DEFAULT_PORT", "app_notebook", "check_source", "serve", "voila_server"]

DEFAULT_PORT = 8866
"""Voila's own default port."""
NOTEBOOK_NAME = "gridkit_designer.ipynb"
START_SECONDS = 120.0
"""How long the server may take to answer its first request."""


def check_source(source: str | os.PathLike[str]) -> tuple[str, str]:
    """What ``gridkit app SOURCE`` serves: ``("builtin", name)`` or ``("case", absolute path)``.

    A case file is loaded once here, so a bad one is refused before any server starts.

    Raises
    ------
    CaseError
        When ``source`` is neither a built-in surface nor a readable, valid case file (one
        line naming the file and the key, as ``gridkit run`` does).

    Examples
    --------
    >>> check_source("round_hole")
    ('builtin', 'round_hole')
    >>> check_source("no_such_roof")
    Traceback (most recent call last):
    ...
    gridkit.errors.CaseError: 'no_such_roof' is neither a built-in surface (...) that exists
    """
    from gridkit.cases import builtin_names, load_case

    text = os.fspath(source)
    if text in builtin_names():
        return "builtin", text
    path = Path(text)
    if not path.is_file():
        raise CaseError(f"{text!r} is neither a built-in surface ({', '.join(builtin_names())})"
                        " nor a case file (.toml) that exists")
    load_case(path)  # refuses a bad case with its one-line message
    return "case", str(path.resolve())


def app_notebook(kind: str, value: str, export_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The one-cell notebook (nbformat 4, as a dict) that shows the designer of a source.

    Parameters
    ----------
    kind, value : str
        What :func:`check_source` returned.
    export_dir : path
        The folder the Export button writes into (``design.json`` by default).
    """
    if kind not in ("builtin", "case"):
        raise GridkitError(f"kind must be 'builtin' or 'case', got {kind!r}")
    load = (f"builtin_surface({value!r})" if kind == "builtin" else
            f"load_case({value!r})")
    export = os.fspath(Path(export_dir).resolve() / "design.json")
    source = ("from gridkit.cases import builtin_surface, load_case\n"
              "from gridkit.widgets import Designer\n\n"
              f"Designer({load}, export_path={export!r})")
    return {"nbformat": 4, "nbformat_minor": 5,
            "metadata": {"kernelspec": {"name": "python3", "display_name": "Python 3",
                                        "language": "python"}},
            "cells": [{"cell_type": "code", "id": "designer", "metadata": {},
                       "execution_count": None, "outputs": [], "source": source}]}


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        # as a server binds: a port left in TIME_WAIT by a stopped server is free
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _wait_until_up(url: str, child: subprocess.Popen, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if child.poll() is not None:
            return False
        try:  # any answer, a 404 for this path included, means the server is up
            with urllib.request.urlopen(url + "gridkit-app-ready", timeout=2):
                return True
        except urllib.error.HTTPError:
            return True
        except (urllib.error.URLError, OSError):
            pass
        time.sleep(0.25)
    return False


def _stop(child: subprocess.Popen) -> None:
    """SIGTERM (Voila stops cleanly on it), then kill after 10 s."""
    if child.poll() is None:
        child.send_signal(signal.SIGTERM)
        try:
            child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


@contextlib.contextmanager
def voila_server(notebook: str | os.PathLike[str], port: int, *,
                 log: IO[str] | None = None,
                 start_seconds: float = START_SECONDS) -> Iterator[tuple[str, Any]]:
    """Run Voila on ``notebook`` at ``127.0.0.1:port`` for the ``with`` block.

    Yields ``(url, process)`` once the server answers; stops it (SIGTERM, then kill after 10 s)
    when the block ends. Voila runs in a session of its own, so a Ctrl-C at the terminal
    reaches only the caller, which stops the server itself.

    Raises
    ------
    GridkitError
        The port is taken, or the server did not start in ``start_seconds`` (with the last
        line of its log when ``log`` is not given).
    """
    require("voila", "app", "gridkit app")
    if not (isinstance(port, int) and 0 < port < 65536):
        raise GridkitError(f"port must be an integer in 1-65535, got {port!r}")
    if not _port_free(port):
        raise GridkitError(f"port {port} on 127.0.0.1 is in use; give another with --port")
    notebook = Path(notebook).resolve()
    with tempfile.TemporaryDirectory(prefix="gridkit-voila-") as folder:
        log_path = Path(folder) / "voila.log"
        with contextlib.ExitStack() as stack:
            stream: Any = log if log is not None else stack.enter_context(
                open(log_path, "w", encoding="utf-8"))
            url = f"http://127.0.0.1:{port}/"
            command = [sys.executable, "-m", "voila", str(notebook), f"--port={port}",
                       "--Voila.ip=127.0.0.1", "--Voila.port_retries=0", "--no-browser"]
            child = subprocess.Popen(command, cwd=notebook.parent, stdin=subprocess.DEVNULL,
                                     stdout=stream, stderr=subprocess.STDOUT,
                                     start_new_session=True)
            try:
                if not _wait_until_up(url, child, start_seconds):
                    _stop(child)
                    last = ""
                    if log is None:
                        stream.flush()
                        lines = [t for t in log_path.read_text(encoding="utf-8").splitlines()
                                 if t.strip()]
                        last = f": {lines[-1].strip()}" if lines else ""
                    raise GridkitError(f"the designer's server (Voila) did not start{last}")
                yield url, child
            finally:
                _stop(child)


def serve(source: str | os.PathLike[str], *, port: int = DEFAULT_PORT,
          open_browser: bool = True, log: IO[str] | None = None,
          ready: Callable[[str], None] | None = None) -> int:
    """Serve the designer of ``source`` with Voila on ``127.0.0.1:port`` until Ctrl-C.

    Parameters
    ----------
    source : str or path
        A built-in surface name or a case file (:func:`check_source`).
    port : int
        The port; it must be free.
    open_browser : bool
        Open the page in the default browser once the server answers.
    log : text stream, optional
        Where Voila's log goes (default: a temporary file, whose last line is shown when the
        server fails to start).
    ready : callable, optional
        Called with the page's URL once the server answers (the CLI prints it).

    Returns
    -------
    int
        0 after Ctrl-C (or SIGTERM) stopped the server.

    Raises
    ------
    CaseError
        A bad source (before any server starts).
    MissingExtraError
        Voila is not installed (the ``app`` extra).
    GridkitError
        The port is taken, the server did not start, or it stopped by itself.
    """
    kind, value = check_source(source)
    require("voila", "app", "gridkit app")
    require("ipywidgets", "app", "gridkit app")

    def on_term(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    export_dir = Path.cwd()
    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        with tempfile.TemporaryDirectory(prefix="gridkit-app-") as folder:
            notebook = Path(folder) / NOTEBOOK_NAME
            notebook.write_text(json.dumps(app_notebook(kind, value, export_dir)),
                                encoding="utf-8")
            with voila_server(notebook, port, log=log) as (url, child):
                if ready is not None:
                    ready(url)
                if open_browser:
                    import webbrowser

                    webbrowser.open(url)
                child.wait()
                if child.returncode not in (0, -signal.SIGTERM):
                    raise GridkitError(f"the designer's server (Voila) stopped with exit "
                                       f"code {child.returncode}")
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0
