"""The PPO loss every gnnpolicy PPO recipe trains with."""

from __future__ import annotations

from torchrl.objectives import ClipPPOLoss

__all__ = ["clip_ppo_loss"]


def clip_ppo_loss(actor, critic, *, clip_epsilon: float, entropy_coeff: float, critic_coeff: float) -> ClipPPOLoss:
    """The recipes' PPO loss: TorchRL's ``ClipPPOLoss`` with an l2 value loss, advantages
    normalised per minibatch, and an entropy bonus only when ``entropy_coeff > 0``.

    ``functional=False``: the loss calls ``actor`` and ``critic`` as they are (PPO has no target
    networks). TorchRL's default swaps their parameters in on each call, and Dynamo's trace of
    those swaps is most of a warm compile's time.
    The same parameters in the same order, the same losses and gradients (``tests/test_update.py``).

    Example:
        >>> import gnnpolicy
        >>> from gnnpolicy.modules import make_mlp_actor, make_mlp_critic
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, seed=0)
        >>> loss = clip_ppo_loss(make_mlp_actor(env), make_mlp_critic(env), clip_epsilon=0.2,
        ...                      entropy_coeff=0.0, critic_coeff=0.5)
        >>> loss.functional
        False
    """
    return ClipPPOLoss(
        actor, critic, clip_epsilon=clip_epsilon, entropy_bonus=entropy_coeff > 0, entropy_coeff=entropy_coeff,
        critic_coeff=critic_coeff, loss_critic_type="l2", normalize_advantage=True, functional=False,
    )
