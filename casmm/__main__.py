"""``python -m casmm``: the command line (:mod:`casmm.cli`)."""

from casmm.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
