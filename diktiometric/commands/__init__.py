"""One module per CLI subcommand: ``add_arguments(parser)`` and ``run(args) -> int``.

Modules import their heavy dependencies inside ``run`` so that ``--help`` stays instant.
"""
