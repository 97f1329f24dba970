"""The ``sculptjax`` command. Subcommands live one per file in ``sculptjax/commands/``.

User errors (``sculptjax.errors.SculptError``) print as one line on stderr and exit with status 2,
never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import warnings

from sculptjax import __version__
from sculptjax.errors import SculptError

__all__ = ["main", "build_parser"]

_DESCRIPTION = """\
sculptjax — precise, 3D-aware image editing (Image Sculpting, CVPR 2024) in JAX.

Lift an object in a photo to a textured 3D mesh, edit the mesh with exact operations (pose,
rotate, translate, carve, compose, drag), render it coarsely with depth, and restore
photo-realism with SDXL. Every stage is a subcommand; `sculptjax demo` runs them on a built-in
scene with no downloads. Model weights are read from local folders only.
"""

# The order in which subcommands are listed in --help.
_ORDER = ["demo", "info", "render", "edit", "rig", "editor", "reconstruct", "extract", "enhance", "eval", "sculpt", "sweep"]


def _command_modules():
    import sculptjax.commands as pkg

    names = [m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_")]
    names.sort(key=lambda n: (_ORDER.index(n) if n in _ORDER else len(_ORDER), n))
    return [importlib.import_module(f"sculptjax.commands.{n}") for n in names]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own usage errors: one line, exit 2
        msg = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: error: {msg} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sculptjax", description=_DESCRIPTION,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"sculptjax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for mod in _command_modules():
        mod.add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        print(f"sculptjax {args.command}: warning: {' '.join(str(message).split())}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.showwarning = one_line_warning
            rc = args.func(args)
    except SculptError as e:
        msg = " ".join(str(e).split())
        print(f"sculptjax {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sculptjax: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
