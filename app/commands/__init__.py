"""Subcommands of ``lcsim``: one module per command, each exposing ``register(subparsers)``.

``register`` adds the command's parser and sets ``func=handler(args) -> int``. It must be
cheap: import heavy modules inside the handler, since ``lcsim --help`` imports every
command module. :mod:`app.cli` finds the modules here by name; a missing one is simply
not offered.
"""
