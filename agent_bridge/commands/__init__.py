"""Subcommands of ``emomorph``: one module each, discovered by :mod:`agent_bridge.cli`.

A command module defines ``NAME``, ``HELP`` and ``register(parser)`` (adds its arguments) and
``run(args) -> int``. Heavy imports belong inside ``run`` so ``emomorph --help`` stays fast.
"""
