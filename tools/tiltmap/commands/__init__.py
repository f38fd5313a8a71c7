"""Subcommands of ./tiltmap: each module here defines `register(subparsers)`, which adds its
parser(s) and sets `func` (called with the parsed args, returns the exit code)."""
