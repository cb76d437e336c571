"""The ``hmdo`` command: one entry point, one subcommand group per package.

Every command has ``--help`` with an example, exits 0 on success and 2 on bad input with one clear
line on stderr (``hmdo: error: <file>: <field>: <what was expected>``).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from hmdo_geom import __version__

log = logging.getLogger("hmdo")

#: Modules contributing a subcommand group through ``register(groups)``, in help order. A module
#: whose package is not installed is skipped; any other import error propagates.
COMMAND_GROUPS = (
    "hmdo_geom.synth.cli",
    "template_builder.cli",
    "calibration.cli",
    "hmdo_geom.capture.cli",
    "hmdo_geom.hand.cli",
    "hmdo_geom.segment.cli",
    "hmdo_geom.objpose.cli",
    "hmdo_geom.deform.cli",
    "hmdo_geom.pipeline_cli",
    "hmdo_geom.archive_cli",
    "hmdo_geom.demo_cli",
)


def module_exists(name: str) -> bool:
    """Whether module ``name`` (dotted) can be imported, without importing it (its parents are, as Python does)."""
    parent = name.rpartition(".")[0]
    if parent and not module_exists(parent):
        return False
    return importlib.util.find_spec(name) is not None


def add_frames_argument(p: argparse.ArgumentParser, help: str = "frames a:b (b excluded; either end may be "
                                                                "omitted; one index k for k:k+1)") -> None:
    """``--frames a:b`` (parsed by :func:`hmdo_geom.frame_range.parse_frames` when the command runs; None: all)."""
    p.add_argument("--frames", metavar="A:B", help=help)


class _DeprecatedAlias(argparse.Action):
    """A hidden old spelling of a flag: stores into the new flag's dest and logs a deprecation warning.

    ``nargs=0`` stores ``const`` (the old spelling of a ``store_true`` flag); ``nargs="?"`` stores
    ``const`` when no value follows, as the new flag does.
    """

    def __init__(self, option_strings, dest, new: str = "", **kw) -> None:
        self.new = new
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        log.warning("%s is deprecated; use %s (the old spelling goes in the next release)", option_string, self.new)
        setattr(namespace, self.dest, self.const if self.nargs == 0 else values)


def add_deprecated_alias(p, old: str, new: str, *, dest: str, type=None, nargs=None, const=None,
                         choices=None) -> None:
    """Accept ``old`` as a hidden alias of ``new`` (same ``dest``) that logs a deprecation warning.

    Parameters
    ----------
    p : argparse.ArgumentParser or an argument group (a mutually exclusive group keeps the alias exclusive)
    old, new : the old and the new spelling (``new`` only names the replacement in the warning)
    dest : the new flag's ``dest``
    type, nargs, const, choices : as the new flag's (``nargs=0, const=True`` for a ``store_true`` flag)
    """
    p.add_argument(old, dest=dest, type=type, nargs=nargs, const=const, choices=choices, action=_DeprecatedAlias,
                   new=new, help=argparse.SUPPRESS, default=argparse.SUPPRESS)


def add_input_argument(p: argparse.ArgumentParser, dest: str, *, old: str, help: str, type=Path,
                       metavar: str | None = None) -> None:
    """The input a command processes, positional; ``old`` (its earlier required flag) stays a hidden alias.

    The positional is optional to argparse (``nargs="?"``) so that the old flag can stand in for it;
    :func:`parse_args` then requires one of the two and fills ``dest`` from the old flag.
    """
    # no type here: argparse would convert the SUPPRESS default of an absent "?" positional; parse_args converts
    p.add_argument(dest, nargs="?", help=help, metavar=metavar or dest.upper(), default=argparse.SUPPRESS)
    add_deprecated_alias(p, old, metavar or dest.upper(), dest=f"_old_{dest}")
    p.set_defaults(_inputs=(*(p.get_default("_inputs") or ()), (dest, old, metavar or dest.upper(), type)))


def option_default(cls, name: str):
    """The default of field ``name`` of dataclass ``cls``, without building one (for options with required fields)."""
    import dataclasses

    f = next((f for f in dataclasses.fields(cls) if f.name == name), None)
    if f is None:
        raise AttributeError(f"{cls.__name__}: no field {name!r}")
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise AttributeError(f"{cls.__name__}.{name}: no default")


def add_n_frames_argument(p: argparse.ArgumentParser, *, default: int | None, help: str,
                          required: bool = False) -> None:
    """``--n-frames N``: how many frames to make (``--frames N``, the old spelling, kept as a hidden alias)."""
    p.add_argument("--n-frames", type=int, default=default, required=False, help=help, metavar="N")
    add_deprecated_alias(p, "--frames", "--n-frames", dest="n_frames", type=int)
    if required:
        require_option(p, "n_frames", "--n-frames")


def require_option(p: argparse.ArgumentParser, dest: str, flag: str) -> None:
    """Make ``flag`` required in :func:`parse_args` rather than in argparse, so that a deprecated alias satisfies it."""
    p.set_defaults(_required=(*(p.get_default("_required") or ()), (dest, flag)))


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps the examples' line breaks and shows defaults."""


def add_command(group: argparse._SubParsersAction, name: str, func, *, help: str, example: str
                ) -> argparse.ArgumentParser:
    """Add a subcommand whose ``--help`` ends with an example; ``func(args) -> int | None`` runs it."""
    p = group.add_parser(name, help=help, description=help, epilog=f"example:\n  {example}",
                         formatter_class=HelpFormatter)
    p.set_defaults(func=func)
    return p


def add_group(groups: argparse._SubParsersAction, name: str, *, help: str, description: str,
              examples: list[str]) -> argparse._SubParsersAction:
    """Add a subcommand group (``hmdo NAME COMMAND``) whose ``--help`` ends with examples; returns its subparsers.

    Several packages may contribute to one group (``hmdo object`` gets ``segment`` from ``segment/``,
    ``pose`` from ``objpose/`` and ``deform`` from ``deform/``): a second call with the same name returns
    the first call's subparsers and appends its examples to the group's help.
    """
    known = groups.__dict__.setdefault("_hmdo_groups", {})
    if name in known:
        g, sub = known[name]
        g.epilog += "".join(f"\n  {e}" for e in examples)
        return sub
    g = groups.add_parser(name, help=help, description=description, formatter_class=HelpFormatter,
                          epilog="example:\n" + "\n".join(f"  {e}" for e in examples))
    sub = g.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    known[name] = (g, sub)
    return sub


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hmdo", formatter_class=HelpFormatter,
        description="HMDO-geom: multi-view capture and reconstruction of hands manipulating deformable objects.",
        epilog="example:\n  hmdo synth rig --out rig.json\n"
               "  hmdo synth render --rig rig.json --kind tiger --out session")
    parser.add_argument("--version", action="version", version=f"hmdo-geom {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    groups = parser.add_subparsers(dest="group", metavar="GROUP")
    groups.required = True
    for name in COMMAND_GROUPS:
        if module_exists(name):
            importlib.import_module(name).register(groups)
    return parser


def parse_args(argv: Sequence[str] | None = None, parser: argparse.ArgumentParser | None = None
               ) -> argparse.Namespace:
    """Parse ``argv`` (the whole ``hmdo`` line) and settle what argparse cannot: required inputs given by an old flag.

    Exits 2 with argparse's usage line when a required input (a flag of :func:`require_option`, a
    positional of :func:`add_input_argument`) is missing.
    """
    parser = parser or build_parser()
    args = parser.parse_args(argv)
    missing = [flag for dest, flag in vars(args).pop("_required", ()) if getattr(args, dest, None) is None]
    if missing:
        parser.error(f"the following arguments are required: {', '.join(missing)}")
    for dest, old, metavar, convert in vars(args).pop("_inputs", ()):
        given = vars(args).pop(f"_old_{dest}", None)
        if getattr(args, dest, None) is not None and given is not None:
            parser.error(f"{metavar}: given twice (positional and {old}); give it once")
        value = getattr(args, dest, None) if given is None else given
        if value is None:
            parser.error(f"the following arguments are required: {metavar}")
        setattr(args, dest, value if convert is None else convert(value))
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname).1s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except PermissionError as exc:  # an input it may not read, or an output folder it may not write
        print(f"hmdo: error: {exc.filename or ''}: permission denied ({exc.strerror or 'not allowed'})",
              file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"hmdo: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hmdo: interrupted (rerun the same command to resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
