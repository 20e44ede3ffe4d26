"""One module per ``autonav`` sub-command.

Each module defines ``register(subparsers)``, which adds its parser and sets ``func`` to a callable
``(argparse.Namespace) -> int``. :mod:`autonav.cli` discovers the modules here, so adding a command is
adding a file.
"""
