"""TorchRL losses, changed where the change pays and the losses stay the same."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import TD3Loss

from gnnpolicy.compat import clear_loss_weakrefs, detached_qvalue_params

__all__ = ["FirstCriticTD3Loss"]


class FirstCriticTD3Loss(TD3Loss):
    """TorchRL's ``TD3Loss`` whose actor loss runs only the first Q network.

    TD3's actor loss is ``-Q_1(s, pi(s))`` (Fujimoto et al., 2018). TorchRL's ``actor_loss``
    evaluates every Q network under ``vmap`` and keeps the first; with GGNN critics the unused
    ones cost as much as the used one. This one evaluates the first alone, with the same
    (detached) parameters: the same loss and the same actor gradients (``tests/test_td3_modules.py``).
    The critic loss, the targets and everything else are TorchRL's.

    Arguments and outputs as ``TD3Loss``; the actor loss's metadata
    ``state_action_value_actor`` is ``[1, *batch]`` (the first critic's values) instead of
    ``[num_qvalue_nets, *batch]``.

    Example:
        >>> import gnnpolicy, torch
        >>> env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2)
        >>> actor, qvalue = gnnpolicy.make_td3_actor_critic("mlp", env, hidden_sizes=(16,))
        >>> loss = FirstCriticTD3Loss(actor, qvalue, action_spec=env.action_spec_unbatched)
        >>> batch = env.rollout(4, actor, break_when_any_done=False)
        >>> sorted(k for k in loss(batch).keys() if k.startswith("loss"))
        ['loss_actor', 'loss_qvalue']
        >>> env.close()
    """

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        weights = self._maybe_get_priority_weight(tensordict)
        actor_td = tensordict.select(*self.actor_network.in_keys, strict=False)
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            actor_td = self.actor_network(actor_td)
        first_critic = detached_qvalue_params(self)[0]
        with first_critic.to_module(self.qvalue_network, preserve_module_state=False):
            value = self.qvalue_network(actor_td.select(*self.qvalue_network.in_keys, strict=False)).get(
                self.tensor_keys.state_action_value).squeeze(-1)
        loss = self._reduce_loss(-value, tensordict=tensordict, weights=weights)
        clear_loss_weakrefs(self, tensordict, "actor_network_params", "qvalue_network_params",
                            "target_actor_network_params", "target_qvalue_network_params")
        return loss, {"state_action_value_actor": value.detach().unsqueeze(0)}
