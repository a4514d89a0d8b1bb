"""Sub-commands of ``casmm``, one module each; each defines ``add_parser(subparsers)``.

:data:`casmm.cli.COMMANDS` lists them explicitly (no discovery), so a new command is a new
module here plus one entry there. Shared helpers (output folders, metric printing, the gains
option) are in :mod:`casmm.commands._common`. A handler raises
:class:`casmm.errors.CliError` (or another :class:`~casmm.errors.CasmmError`) for user errors,
which the CLI prints as one line with exit status 2. No module here imports :mod:`casmm.cli`.

Building the parser must stay light: ``casmm --version``, ``--help`` and argument errors import
every module here and call every ``add_parser``, and answer before CasADi, NumPy or any layer below
the commands is imported (issue 28; tests/commands/test_lazy_imports.py). So a module imports only
:mod:`casmm.errors`, :mod:`casmm.modes` and :mod:`casmm.commands._common` at its top; the rest is
imported inside the function that runs the command. A choice list or default the help shows that
lives in a heavy module is written out here, next to a test that it equals its source.
"""
