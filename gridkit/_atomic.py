"""Atomic writes, the one implementation every writer uses (private).

- :func:`write_files` (and :func:`write_file` for one target): each job ``(target, produce)``
  writes a temporary file beside its target (``produce(temporary_path)``), and only when every
  one is complete are they renamed over their targets, both or neither (used by
  :func:`gridkit.exchange.write`, and so by the designer's Export and ``gridkit run``'s CAD
  outputs);
- :func:`move_into`: move finished files from a temporary directory into an existing output
  directory, all or nothing, putting back what was there if a move fails (``gridkit run``'s
  outputs, see :func:`gridkit.cases.run_case`);
- :func:`write_directory`: a whole new directory of files appears at once, by one rename of a
  finished temporary directory (a sweep's variants, :mod:`gridkit.exploration`).

An interrupted or failed write never leaves a half-written target.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

from gridkit.errors import ExchangeError, GridkitError

__all__ = ["Job", "Producer", "bytes_producer", "move_into", "pieces_producer", "text_producer",
           "write_directory", "write_file", "write_files"]

#: writes the content of one file to the temporary path it is given
Producer = Callable[[str], None]
#: a target path and the producer of its content
Job = tuple[Path, Producer]


def _file_mode(target: Path) -> int:
    """Permissions for a new file: the existing target's, else 0o666 less the umask
    (``mkstemp`` creates files readable by the owner only)."""
    with contextlib.suppress(OSError):
        return target.stat().st_mode & 0o777
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


def write_file(target: Path, produce: Producer) -> None:
    """Run ``produce(temporary_path)`` then rename the temporary file over ``target``."""
    write_files([(target, produce)])


def _check_target(target: Path) -> None:
    """A target a write can replace: its directory exists and it is not itself a directory."""
    directory = target.parent
    if not directory.is_dir():
        # the nearest ancestor that exists says which problem it is
        ancestor = directory
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if ancestor.exists() and not ancestor.is_dir():
            raise ExchangeError(f"cannot write '{target}': '{ancestor}' is not a directory "
                                "(it is a file); write into a directory")
        raise ExchangeError(f"cannot write '{target}': directory '{directory}' does not exist")
    if target.is_dir():
        raise ExchangeError(f"cannot write '{target}': it is a directory; give a file path, or "
                            "remove or rename the directory")
    if os.path.lexists(target) and not target.is_file():
        raise ExchangeError(f"cannot write '{target}': it exists and is not a regular file")


def _os_reason(err: BaseException) -> str:
    """An OSError's reason without the (temporary) file names it quotes."""
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    return f"{type(err).__name__}: {err}"


def write_files(jobs: Sequence[Job]) -> None:
    """Write every ``(target, produce)`` job to a temporary file beside its target, and only
    when all are complete rename them over their targets.

    Both or neither: every target is checked first (directory exists, target not a directory),
    the temporary files live in the targets' directories (so each rename is atomic on one
    file system), and with several targets each original is kept (a hard link, else a copy)
    before its rename, so that if a later rename fails the earlier targets are put back. On any
    failure the temporary files are removed and every target is as it was.
    """
    temporaries: list[str] = []
    backups: dict[Path, str] = {}     # target -> its original, kept aside
    replaced: list[Path] = []
    target = jobs[0][0]
    try:
        for target, _ in jobs:
            _check_target(target)
        for target, produce in jobs:
            handle, temporary = tempfile.mkstemp(
                dir=target.parent, prefix=f".{target.stem}.", suffix=f"{target.suffix}.tmp"
            )
            os.close(handle)
            temporaries.append(temporary)
            produce(temporary)
            if not os.path.exists(temporary) or os.path.getsize(temporary) == 0:
                raise ExchangeError("the writer produced an empty file")
            os.chmod(temporary, _file_mode(target))
        several = len(jobs) > 1
        for (target, _), temporary in zip(jobs, temporaries, strict=True):
            if several and os.path.lexists(target):
                backup = f"{temporary}.previous"
                try:
                    os.link(target, backup, follow_symlinks=False)
                except OSError:
                    shutil.copy2(target, backup, follow_symlinks=False)
                backups[target] = backup
            os.replace(temporary, target)
            replaced.append(target)
    except BaseException as err:
        for done in reversed(replaced):  # put back what was already replaced
            with contextlib.suppress(OSError):
                if done in backups:
                    os.replace(backups.pop(done), done)
                else:
                    os.unlink(done)
        for leftover in (*temporaries, *backups.values()):
            with contextlib.suppress(OSError):
                os.unlink(leftover)
        if isinstance(err, ExchangeError) and str(err).startswith("cannot write '"):
            raise
        if isinstance(err, Exception):
            reason = str(err) if isinstance(err, GridkitError) else _os_reason(err)
            for (job_target, _), temporary in zip(jobs, temporaries, strict=False):
                reason = reason.replace(temporary, str(job_target))  # never the temporary name
            raise ExchangeError(f"cannot write '{target}': {reason}") from err
        raise
    for backup in backups.values():
        with contextlib.suppress(OSError):
            os.unlink(backup)


def text_producer(make_text: Callable[[], str]) -> Producer:
    """A producer writing ``make_text()`` (called inside the atomic write) as UTF-8."""

    def produce(temporary: str) -> None:
        text = make_text()
        with open(temporary, "w", encoding="utf-8", newline="\n") as handle:
            handle.write(text)

    return produce


def bytes_producer(make_data: Callable[[], bytes]) -> Producer:
    """A producer writing ``make_data()`` (called inside the atomic write)."""

    def produce(temporary: str) -> None:
        data = make_data()
        with open(temporary, "wb") as handle:
            handle.write(data)

    return produce


def pieces_producer(make_pieces: Callable[[], Iterable[bytes]]) -> Producer:
    """A producer writing the byte strings of ``make_pieces()`` (called inside the atomic
    write) one after the other."""

    def produce(temporary: str) -> None:
        with open(temporary, "wb") as handle:
            for piece in make_pieces():
                handle.write(piece)

    return produce


def move_into(tmp: Path, out: Path, names: Sequence[str], stale: Sequence[str] = (), *,
              error: type[GridkitError] = GridkitError) -> None:
    """Move ``tmp/<name>`` over ``out/<name>`` for every name, then remove ``out/<name>`` for
    every stale name, all or nothing.

    Each original is first kept in ``tmp/.previous/`` (a hard link, so ``out/<name>`` never
    goes missing; a move where hard links are not available); a stale file is moved there. If
    a move fails, the files already moved are taken back out and the originals (stale ones
    too) put back, and the OSError is raised.

    Raises
    ------
    error
        If the rollback itself failed: the message says where the originals are kept.
    """
    previous = tmp / ".previous"
    previous.mkdir()
    kept: dict[str, str] = {}   # name -> "link" (original still in out) or "moved"
    moved: list[str] = []       # names whose new file is in out
    removed: list[str] = []     # stale names moved out of out into previous
    try:
        for name in names:
            target = out / name
            if os.path.lexists(target):
                try:
                    os.link(target, previous / name, follow_symlinks=False)
                    kept[name] = "link"
                except OSError:
                    os.replace(target, previous / name)
                    kept[name] = "moved"
            os.replace(tmp / name, target)
            moved.append(name)
        for name in stale:
            os.replace(out / name, previous / name)
            removed.append(name)
    except BaseException:
        try:
            for name in reversed(removed):
                os.replace(previous / name, out / name)
            for name in reversed(names):
                target = out / name
                if name in moved and name not in kept:
                    os.unlink(target)
                elif name in moved or kept.get(name) == "moved":
                    os.replace(previous / name, target)
        except OSError as exc:
            raise error(f"{out}: cannot put the previous outputs back after a failed "
                            f"move ({exc.strerror or exc}); they are kept in {previous}"
                            ) from exc
        raise


def write_directory(target: Path, files: Mapping[str, str | bytes], *,
                    replace: bool = False) -> bool:
    """Make the directory ``target`` holding ``files`` (name -> text or bytes), all at once.

    The files are written into a temporary directory beside ``target``, which is then renamed
    to ``target``: ``target`` is either absent or complete, whatever interrupts the write.
    An existing ``target`` is left as it is (returns False) unless ``replace``, when it is
    renamed aside, the new one renamed into place and the old one removed (if the second
    rename fails the old one is put back).

    Returns
    -------
    bool
        Whether ``target`` now holds ``files``.

    Raises
    ------
    OSError
        The temporary directory cannot be written or renamed (nothing is left behind).
    """
    import secrets

    target = Path(target)
    if target.exists() and not replace:
        return False
    tmp = target.parent / f".{target.name}.tmp-{secrets.token_hex(6)}"
    tmp.mkdir()
    try:
        for name, content in files.items():
            mode = "wb" if isinstance(content, bytes) else "w"
            with open(tmp / name, mode, **({} if mode == "wb" else
                                          {"encoding": "utf-8", "newline": "\n"})) as handle:
                handle.write(content)
        if not target.exists():
            try:
                os.rename(tmp, target)
                return True
            except OSError:
                if not target.is_dir() or replace:
                    raise
                shutil.rmtree(tmp, ignore_errors=True)   # another writer finished it first
                return False
        old = target.parent / f".{target.name}.old-{secrets.token_hex(6)}"
        os.rename(target, old)
        try:
            os.rename(tmp, target)
        except OSError:
            os.rename(old, target)
            raise
        shutil.rmtree(old, ignore_errors=True)
        return True
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
