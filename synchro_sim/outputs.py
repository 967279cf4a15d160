"""Output files of the command-line tools: checked before any work, written atomically.

Every tool that writes files (``synchro-sim run|sweep``, ``synchro-bag
plot|compare|report|analyze|replay``) does two things with this module:

1. :func:`check_output` / :func:`check_output_dir` on every output path right
   after parsing its options, before it loads or computes anything. A path
   that cannot be written (missing directory, read-only or kernel file
   system, a directory where a file is wanted, a device such as
   ``/dev/full``, an unsupported plot format, the same file named twice)
   raises :class:`OutputError`, a ``ValueError`` whose message is one line:
   the tool prints it and exits with code 2.
2. :class:`OutputFiles` to write: each file goes to a hidden temporary file
   in its destination directory and is renamed into place only when every
   output of the command has been written, so a failure (a full disk, an
   exception, Ctrl-C) leaves neither a partial file nor a temporary one, and
   no earlier output of the same command either.

JSON is strict: :func:`dumps_json` writes non-finite floats (NaN, +/-inf) as
``null`` and never emits the ``NaN``/``Infinity`` tokens that strict JSON
readers reject. CSV cells use :func:`csv_number`: a non-finite value is an
empty cell.
"""
from __future__ import annotations

import json
import math
import os
import stat
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from .yamlio import quote_path

__all__ = ["OutputError", "PLOT_FORMATS", "check_output", "check_output_dir", "check_outputs",
           "OutputFiles", "dumps_json", "finite_or_none", "csv_number"]

#: File formats the plot outputs accept (matplotlib's Agg canvas, no extra packages).
PLOT_FORMATS = ("png", "pdf", "svg")


class OutputError(ValueError):
    """An output path that cannot be written; the message is one line."""


def _nearest_existing(p: Path) -> Path:
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe(directory: Path, label: str) -> None:
    """Create and remove a temporary file in ``directory`` (as root, permission bits prove nothing)."""
    try:
        fd, name = tempfile.mkstemp(dir=directory, prefix=".synchro-probe-")
    except OSError as exc:
        raise OutputError(f"{label}: cannot write into {directory}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(name)


def check_output(path: str | os.PathLike, what: str = "output", *, make_parents: bool = False,
                 formats: Iterable[str] | None = None) -> Path:
    """Check that a file can be written at ``path``; return the path to write.

    Parameters
    ----------
    path
        The output file. An existing regular file is replaced; a symbolic
        link to one keeps the link and replaces its target.
    what
        How the message names the output (an option such as ``--json``).
    make_parents
        Allow missing parent directories (they are created when writing);
        otherwise the parent directory must exist.
    formats
        Allowed file name suffixes (without the dot), e.g. :data:`PLOT_FORMATS`.

    Raises
    ------
    OutputError
        With a one-line reason.
    """
    text = os.fspath(path)
    label = f"{what} {quote_path(text)}"
    if not text.strip():
        raise OutputError(f"{what}: empty output path")
    p = Path(text)
    if formats is not None:
        allowed = tuple(formats)
        if p.suffix.lower().lstrip(".") not in allowed:
            raise OutputError(f"{label}: unsupported file type {p.suffix or '(none)'!r}; use one of "
                              + ", ".join("." + f for f in allowed))
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OutputError(f"{label}: {exc.strerror or exc}") from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{label}: is a directory; give a file name")
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{label}: is not a regular file (a device, pipe or socket); "
                              "give the name of a regular file")
        p = Path(os.path.realpath(p))
    parent = p.parent
    if not parent.exists():
        if not make_parents:
            raise OutputError(f"{label}: directory {quote_path(parent)} does not exist")
        parent = _nearest_existing(parent)
    if not parent.is_dir():
        raise OutputError(f"{label}: {quote_path(parent)} is not a directory")
    _probe(parent, label)
    return p


def check_output_dir(path: str | os.PathLike, what: str = "output folder") -> Path:
    """Check that ``path`` is (or can be created as) a writable directory; return it.

    The directory itself is created by :class:`OutputFiles` when the first
    file is written into it (and removed again if that write fails).
    """
    text = os.fspath(path)
    label = f"{what} {quote_path(text)}"
    if not text.strip():
        raise OutputError(f"{what}: empty path")
    p = Path(text)
    top = _nearest_existing(p)
    if not top.is_dir():
        raise OutputError(f"{label}: {quote_path(top)} is not a directory")
    _probe(top, label)
    return p


def check_outputs(items: Iterable[tuple[Any, str]], **kwargs) -> dict[str, Path]:
    """:func:`check_output` for every ``(path, what)`` whose path is not ``None``.

    Returns ``{what: path}``; refuses one file named by two outputs.
    """
    out: dict[str, Path] = {}
    seen: dict[Path, str] = {}
    for path, what in items:
        if path is None:
            continue
        p = check_output(path, what, **kwargs)
        key = Path(os.path.abspath(p))
        if key in seen:
            raise OutputError(f"{what} and {seen[key]} name the same file {quote_path(path)}")
        seen[key] = what
        out[what] = p
    return out


class OutputFiles:
    """Write several output files atomically, as one unit.

    ::

        with OutputFiles() as out:
            out.write_text(json_path, text)
            out.write_with(png_path, lambda tmp: fig.savefig(tmp))
        # all files are in place here; on any exception none of them is,
        # and no temporary file or newly created directory is left

    A temporary file is hidden (``.<name>.<random>.tmp.<suffix>``; the
    suffix is kept so writers that pick the format from the name still work)
    and lives next to its destination, so the final rename is atomic. Write
    errors raise :class:`OutputError` naming the destination and the OS error.
    """

    def __init__(self):
        self._staged: list[tuple[Path, Path]] = []
        self._created_dirs: list[Path] = []
        self.written: list[Path] = []

    def __enter__(self) -> "OutputFiles":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self._commit()
        else:
            self._rollback()
        return False

    # --- staging
    def temp_path(self, final: str | os.PathLike) -> Path:
        """A new temporary file that becomes ``final`` on success."""
        final = Path(final)
        self._make_dirs(final.parent)
        suffix = final.suffix
        try:
            fd, name = tempfile.mkstemp(dir=final.parent, prefix=f".{final.name}.", suffix=f".tmp{suffix}")
        except OSError as exc:
            raise OutputError(f"cannot write {quote_path(final)}: {exc.strerror or exc}") from None
        os.close(fd)
        tmp = Path(name)
        self._staged.append((tmp, final))
        return tmp

    def write_with(self, final: str | os.PathLike, writer: Callable[[Path], Any]) -> Path:
        """Call ``writer(temp_path)`` to write the file that becomes ``final``."""
        tmp = self.temp_path(final)
        try:
            writer(tmp)
        except OSError as exc:
            raise OutputError(f"cannot write {quote_path(final)}: {exc.strerror or exc}") from None
        return Path(final)

    def write_bytes(self, final: str | os.PathLike, data: bytes) -> Path:
        return self.write_with(final, lambda p: p.write_bytes(data))

    def write_text(self, final: str | os.PathLike, text: str) -> Path:
        return self.write_with(final, lambda p: p.write_text(text, encoding="utf-8"))

    # --- ending
    def _make_dirs(self, d: Path) -> None:
        missing = []
        while not d.exists() and d != d.parent:
            missing.append(d)
            d = d.parent
        for m in reversed(missing):
            try:
                m.mkdir()
            except FileExistsError:
                continue
            except OSError as exc:
                raise OutputError(f"cannot create directory {quote_path(m)}: {exc.strerror or exc}") from None
            self._created_dirs.append(m)

    def _commit(self) -> None:
        mode = _file_mode()
        final = None
        try:
            for tmp, final in self._staged:  # noqa: B007 - final names the file an error is about
                fd = os.open(tmp, os.O_RDONLY)
                try:
                    os.fchmod(fd, mode)
                    os.fsync(fd)
                finally:
                    os.close(fd)
            for tmp, final in self._staged:
                os.replace(tmp, final)
                self.written.append(final)
        except OSError as exc:
            self._rollback()
            raise OutputError(f"cannot write {quote_path(final)}: {exc.strerror or exc}") from None
        self._staged = []

    def _rollback(self) -> None:
        for tmp, _final in self._staged:
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
        self._staged = []
        for d in reversed(self._created_dirs):
            try:
                d.rmdir()
            except OSError:
                pass
        self._created_dirs = []


def _file_mode() -> int:
    """Mode of a new file under the current umask (mkstemp makes them 0600)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every non-finite float (also inside dicts, lists, tuples, numpy arrays) as ``None``."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return finite_or_none(obj.tolist())
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    return obj


def dumps_json(obj: Any, **kwargs) -> str:
    """Strict JSON text of ``obj``: non-finite floats become ``null`` (see :func:`finite_or_none`)."""
    default = kwargs.pop("default", None)
    if default is not None:
        inner = default
        default = lambda o: finite_or_none(inner(o))  # noqa: E731
    return json.dumps(finite_or_none(obj), allow_nan=False, default=default, **kwargs)


def csv_number(value: Any) -> str:
    """A CSV cell for a number: ``repr`` of the float (exact round trip), empty when not finite."""
    if value is None:
        return ""
    v = float(value)
    return repr(v) if math.isfinite(v) else ""
