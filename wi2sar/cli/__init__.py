"""The ``wi2sar`` command line: one module per subcommand, each with ``register(subparsers)``.

Command modules import heavy libraries (jax, trimesh, ...) inside their handlers, so ``wi2sar --help``
stays fast. Handlers raise :class:`wi2sar.errors.UserError` for user mistakes.
"""
