"""Sub-commands of ``casmm``, one module each; each defines ``add_parser(subparsers)``.

:data:`casmm.cli.COMMANDS` lists them explicitly (no discovery), so a new command is a new
module here plus one entry there. Shared helpers (output folders, metric printing, the gains
option) are in :mod:`casmm.commands._common`. A handler raises
:class:`casmm.errors.CliError` (or another :class:`~casmm.errors.CasmmError`) for user errors,
which the CLI prints as one line with exit status 2. No module here imports :mod:`casmm.cli`.
"""
