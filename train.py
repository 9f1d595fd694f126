"""``python train.py ...``: the same as ``jaxplan-train`` (see :mod:`jaxplan.train`)."""

from jaxplan.train import main

if __name__ == "__main__":
    raise SystemExit(main())
