"""CLI subcommands. Each module here defines `register(subparsers)`; cli.py discovers them.

A module's `register` adds one or more subparsers and sets `func=` on each to a callable
taking the parsed `argparse.Namespace` and returning the process exit status.
"""
