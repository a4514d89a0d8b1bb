"""C export of the controller, the plant and the sampled-data closed loop (docs/export.md).

* :mod:`casmm.export.codegen` — :func:`export` (generate, reference data, manifest, publish,
  build), the harness's row files and :func:`function_sha256`;
* :mod:`casmm.export.c_templates` — the hand-written C frame, read from ``templates/*.in``.
"""

from casmm.export.codegen import (C_OPT_FLAGS, C_WARN_FLAGS, GENERATOR_OPTIONS, REFERENCE_ROWS, ExportError,
                                  ExportResult, export, function_sha256, loop_input_row, read_rows, write_rows)

__all__ = ["export", "ExportResult", "ExportError", "C_WARN_FLAGS", "C_OPT_FLAGS", "GENERATOR_OPTIONS",
           "REFERENCE_ROWS", "write_rows", "read_rows", "function_sha256", "loop_input_row"]
