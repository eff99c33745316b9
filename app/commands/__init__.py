"""Sub-commands of the ``crossmon`` CLI, one module each.

Every module here defines ``NAME`` (the sub-command), ``HELP`` (one line),
``configure(parser: argparse.ArgumentParser) -> None`` and ``run(args: argparse.Namespace) -> int``.
``app.cli`` discovers them, so adding a command never touches another command's file.

Import heavy dependencies (FastAPI, SQLAlchemy, plotly) inside ``run``, not at module level:
every command module is imported each time the CLI starts.
"""
