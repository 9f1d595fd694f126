"""The one epoch / minibatch scan that every update rule fits its networks with.

``epochs`` passes over an update's data, each shuffled and split into ``minibatches`` parts, one
Adam step per part, as nested ``lax.scan``s (PureJaxRL's ``_update_epoch`` /
``_update_minbatch``). The policy-gradient update (:mod:`jaxplan.agents.policy_gradient`) and
the branch estimator (:mod:`jaxplan.agents.branch`) differ only in their loss and data.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import optax


def grad_step(loss_fn: Callable) -> Callable:
    """One Adam step of every trained network on one minibatch.

    Args:
        loss_fn: ``(train_params, *minibatch) -> (loss, aux)``, ``train_params`` the dict of the
            trained networks' params.

    Returns:
        ``step(states, minibatch) -> (states, (aux, grad_norms))``: ``states`` the dict of
        ``TrainState`` by network name, ``minibatch`` a tuple of the datasets' parts,
        ``grad_norms`` each network's global gradient norm.
    """
    grad_fn = jax.grad(loss_fn, has_aux=True)

    def step(states: dict, minibatch: tuple):
        train_params = {k: s.params for k, s in states.items()}
        grads, aux = grad_fn(train_params, *minibatch)
        new = {k: states[k].apply_gradients(grads=grads[k]) for k in states}
        return new, (aux, {k: optax.tree.norm(g) for k, g in grads.items()})

    return step


def minibatch_epochs(
    step: Callable, states: dict, data: tuple, key: jax.Array, epochs: int, minibatches: int
):
    """``epochs`` shuffled passes of ``step`` over ``data`` in ``minibatches`` parts.

    Args:
        step: ``(states, minibatch) -> (states, out)`` (:func:`grad_step`).
        states: the trained networks' ``TrainState`` by name.
        data: a tuple of datasets, each a pytree with its own leading size (a multiple of
            ``minibatches``), each shuffled with its own key; a ``None`` entry stays ``None``
            in every minibatch. With one minibatch the whole data is one part, unshuffled.
        key: PRNG key of the shuffles.
        epochs: passes over the data.
        minibatches: parts per pass.

    Returns:
        ``(states, out)``: the fitted states and ``step``'s outputs stacked
        ``(epochs, minibatches, ...)``.
    """

    def shuffled(d, key):
        if d is None:
            return None
        perm = jax.random.permutation(key, jax.tree.leaves(d)[0].shape[0])
        return jax.tree.map(lambda x: x[perm].reshape((minibatches, -1) + x.shape[1:]), d)

    def epoch(states, key):
        if minibatches == 1:
            parts = jax.tree.map(lambda x: x[None], data)
        else:
            keys = (key,) if len(data) == 1 else tuple(jax.random.split(key, len(data)))
            parts = tuple(shuffled(d, k) for d, k in zip(data, keys, strict=True))
        return jax.lax.scan(step, states, parts)

    return jax.lax.scan(epoch, states, jax.random.split(key, epochs))


__all__ = ["grad_step", "minibatch_epochs"]
