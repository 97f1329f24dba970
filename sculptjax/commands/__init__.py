"""CLI subcommands, one per module: each defines ``add_parser(subparsers)`` and ``run(args)``."""
