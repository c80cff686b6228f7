"""Checks of command-line values made before a command does any work.

Every check raises :class:`~rail_core.cli.CliError` with one line that names the flag and
the problem, so ``rail`` prints ``rail: error: ...`` and exits with code 2 before it
builds a model, simulates or writes anything.

Output paths are checked by a probe: the nearest existing ancestor of the path must be
a directory in which a file can be created (a temporary file is created and removed
there).  The probe holds for every user, also for root, for whom permission bits do not
stop writes but a read-only file system, ``/proc`` or a regular file in the path do.
"""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

from rail_core.cli import CliError

__all__ = ['output_file', 'output_dir', 'input_file', 'positive', 'non_negative',
           'finite', 'int_at_least', 'size_limit', 'MAX_BYTES']

#: The largest array a command may allocate for its input or result (bytes).
MAX_BYTES = 2 * 1024 ** 3


def _existing_ancestor(path: Path) -> Path:
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _probe(flag: str, path: Path, where: Path) -> None:
    if not where.is_dir():
        raise CliError(f'{flag} {path}: {where} is not a directory')
    try:
        with tempfile.TemporaryFile(dir=where):
            pass
    except OSError as exc:
        raise CliError(f'{flag} {path}: cannot write in {where} '
                       f'({exc.strerror or exc})') from None


def output_file(path, flag: str = '--out', suffixes: tuple[str, ...] = ()) -> Path:
    """``path`` as a :class:`~pathlib.Path` if a file can be written there."""
    p = Path(path)
    if suffixes and p.suffix not in suffixes:
        raise CliError(f'{flag} must end in {" or ".join(suffixes)}, got {p.name!r}')
    if p.is_dir():
        raise CliError(f'{flag} {p}: is a directory, not a file')
    if p.exists() and not os.access(p, os.W_OK):
        raise CliError(f'{flag} {p}: the file exists and is not writable')
    _probe(flag, p, _existing_ancestor(p.parent if str(p.parent) else Path('.')))
    return p


def output_dir(path, flag: str = '--out') -> Path:
    """``path`` as a :class:`~pathlib.Path` if it is, or can be made, a writable directory."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise CliError(f'{flag} {p}: is a file, not a directory')
    _probe(flag, p, _existing_ancestor(p))
    return p


def input_file(path, flag: str) -> Path:
    """``path`` if it is a readable regular file."""
    p = Path(path)
    if not p.exists():
        raise CliError(f'{flag} {p}: no such file')
    if p.is_dir():
        raise CliError(f'{flag} {p}: is a directory, not a file')
    if not os.access(p, os.R_OK):
        raise CliError(f'{flag} {p}: not readable')
    return p


def finite(value, flag: str) -> float:
    """``value`` if it is a finite number."""
    if value is None or not math.isfinite(value):
        raise CliError(f'{flag} must be a finite number, got {value}')
    return value


def positive(value, flag: str, unit: str = '') -> float:
    """``value`` if it is a finite number above zero."""
    if value is None or not math.isfinite(value) or not value > 0:
        raise CliError(f'{flag} must be a positive number{" of " + unit if unit else ""}, '
                       f'got {value}')
    return value


def non_negative(value, flag: str) -> float:
    """``value`` if it is finite and >= 0."""
    if value is None or not math.isfinite(value) or value < 0:
        raise CliError(f'{flag} must be a finite number >= 0, got {value}')
    return value


def int_at_least(value: int, flag: str, minimum: int) -> int:
    """``value`` if it is an integer >= ``minimum``."""
    if value < minimum:
        raise CliError(f'{flag} must be at least {minimum}, got {value}')
    return value


def size_limit(n_bytes: float, what: str, hint: str, limit: float = MAX_BYTES) -> None:
    """Refuse a request whose arrays would take more than ``limit`` bytes."""
    if not n_bytes <= limit:
        raise CliError(f'{what} would take {n_bytes / 1024 ** 3:.3g} GiB of memory, above '
                       f'the limit of {limit / 1024 ** 3:.3g} GiB; {hint}')
