"""``sis``: the service side's command line.

Each command group lives in its own module with a ``register(subparsers)`` function;
heavy imports (torch, onnxruntime) happen inside the handlers so that ``sis --help``
stays fast.
"""

from __future__ import annotations

import argparse
import sys

from sis_contract.cli_help import command_parser

# module name -> registers these sub-commands
COMMAND_MODULES = (
    "service.cli.serve",  # serve
    "service.cli.demo",  # demo
    "service.cli.db",  # db upgrade|downgrade|current
    "service.cli.dataset",  # dataset validate|export-yolo|import-cvat|import-labelme
    "service.cli.perception",  # train-sfem, export, evaluate-sfem
)


def build_parser() -> argparse.ArgumentParser:
    return command_parser("sis", __doc__.splitlines()[0], COMMAND_MODULES)


def main(argv: list[str] | None = None) -> int:
    """Run a command; an error of setup (a setting, the database, a missing extra, the
    shipped files) is one line on stderr and exit status 2, not a traceback."""
    from pydantic import ValidationError

    from service.cli.serve import SetupError
    from service.resources import ShippedFilesError
    from sis_contract.extras import missing_extra

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.handler(args)
    except ModuleNotFoundError as exc:
        line = missing_extra(f"sis {args.command}", exc, usual="service")
        if line is None:
            raise
        print(line, file=sys.stderr)
        return 2
    except ValidationError as exc:  # a bad SIS_* setting: say which, without a traceback
        if exc.title != "Settings":
            raise
        for error in exc.errors():
            name = "SIS_" + "_".join(str(p) for p in error["loc"]).upper()
            print(f"sis: invalid setting {name}: {error['msg']}", file=sys.stderr)
        return 2
    except (ShippedFilesError, SetupError) as exc:  # not installed, or a folder it cannot make
        print(f"sis: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # the database's setting or server
        from service.db.engine import database_error_line

        line = database_error_line(exc)
        if line is None:
            raise
        print(f"sis: {line}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
