"""``python eval.py ...``: the same as ``jaxplan-eval`` (see :mod:`jaxplan.eval`)."""

from jaxplan.eval import main

if __name__ == "__main__":
    raise SystemExit(main())
