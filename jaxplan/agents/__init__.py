"""The learners: ``make_train(config, phase, mesh=None)`` returns a phase's :class:`Trainer`."""

from jaxplan.agents.a2c import Trainer, make_train

__all__ = ["Trainer", "make_train"]
