"""C export of the controller, the plant and the sampled-data closed loop (docs/export.md).

(Transitional face: the implementation moves here from codegen.py; import these names from
``casmm.export``.)
"""

from casmm.codegen import (C_OPT_FLAGS, C_WARN_FLAGS, GENERATOR_OPTIONS, ExportError, ExportResult, export,
                           function_sha256, loop_input_row, read_rows, write_rows)

__all__ = ["export", "ExportResult", "ExportError", "C_WARN_FLAGS", "C_OPT_FLAGS", "GENERATOR_OPTIONS",
           "write_rows", "read_rows", "function_sha256", "loop_input_row"]
