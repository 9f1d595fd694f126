"""The learner of the modular policy, one idea per module (brax / PureJaxRL's shape).

* :mod:`~jaxplan.agents.networks`: the flax actor and critic, :class:`Networks` (all four);
* :mod:`~jaxplan.agents.rollout`: :func:`collect`, the :class:`Transition`, the carry and the
  behaviour policies;
* :mod:`~jaxplan.agents.policy_gradient`: the A2C / PPO update;
* :mod:`~jaxplan.agents.branch`: the branch estimator and its update;
* :mod:`~jaxplan.agents.sgd`: the epoch / minibatch scan both updates fit with;
* :mod:`~jaxplan.agents.metrics`: the metrics of an update and of a chunk;
* :mod:`~jaxplan.agents.state`: the :class:`Runner` and the phase's settings;
* :mod:`~jaxplan.agents.trainer`: :func:`make_train`, which picks the update and returns the
  :class:`Trainer`;
* :mod:`~jaxplan.agents.losses`, :mod:`~jaxplan.agents.returns`: pure loss and return functions.
"""

from jaxplan.agents.networks import Networks
from jaxplan.agents.rollout import Transition, collect
from jaxplan.agents.state import Runner
from jaxplan.agents.trainer import Trainer, make_train

__all__ = ["Networks", "Runner", "Trainer", "Transition", "collect", "make_train"]
