"""The ``rail`` command line: one tool, one module per subcommand group.

Every module ``rail_core/cli/cmd_<name>.py`` defines ``register(subparsers)`` which adds its
subcommand(s) and sets ``func`` on the parser; the function takes the parsed arguments and
returns an exit code.  :data:`COMMANDS` says which module holds which command, so ``rail
CMD ...`` imports that one module (and what it needs) and not the whole core; ``rail
--help`` and an unknown command load them all, to list every command with its help.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

__all__ = ['main', 'build_parser', 'CliError', 'COMMANDS']

#: Command -> the module of this package that registers it.
COMMANDS = {
    'bag': 'cmd_bag', 'bound': 'cmd_control', 'comfort': 'cmd_comfort', 'design': 'cmd_control',
    'evaluate': 'cmd_control', 'tune': 'cmd_control', 'coupling': 'cmd_coupling',
    'validity': 'cmd_coupling', 'model': 'cmd_model', 'reduce': 'cmd_reduce',
    'pareto': 'cmd_control', 'requirements': 'cmd_requirements', 'simulate': 'cmd_simulate',
    'track': 'cmd_track',
}


class CliError(Exception):
    """A user-facing error: printed as ``rail: error: ...`` with exit code 2."""


def _modules_for(argv: list[str]) -> list[str]:
    """The command modules a command line needs: its command's, or all of them."""
    words = [a for a in argv if not a.startswith('-')]
    if words and words[0] in COMMANDS:
        return [COMMANDS[words[0]]]
    return sorted(set(COMMANDS.values()))


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The ``rail`` parser with the commands ``argv`` needs (all of them without ``argv``)."""
    parser = argparse.ArgumentParser(
        prog='rail',
        description='Active vertical secondary suspension for railway vehicles: model, '
                    'track, comfort, simulation, reduction, control design, bag analysis.')
    parser.add_argument('--version', action='version',
                        version='%(prog)s ' + __import__('rail_core').__version__)
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    names = sorted(set(COMMANDS.values())) if argv is None else _modules_for(argv)
    for name in names:
        importlib.import_module(f'{__name__}.{name}').register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f'rail: error: {exc}', file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        print('rail: interrupted', file=sys.stderr)
        return 130
    except MemoryError:
        print('rail: error: out of memory; ask for a shorter or coarser run', file=sys.stderr)
        return 2
    except OSError as exc:
        # a file-system failure the checks before the work did not foresee
        where = f' {exc.filename}:' if exc.filename else ''
        print(f'rail: error:{where} {exc.strerror or exc}', file=sys.stderr)
        return 2
    except Exception as exc:   # the last resort: one line, the traceback on request
        if os.environ.get('RAIL_TRACEBACK'):
            raise
        print(f'rail: internal error: {type(exc).__name__}: {exc} (RAIL_TRACEBACK=1 '
              f'shows where)', file=sys.stderr)
        return 1


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
