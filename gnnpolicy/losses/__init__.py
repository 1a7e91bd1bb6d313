"""TorchRL losses as gnnpolicy's recipes use them: PPO's clipped objective and TD3's, whose actor
loss runs only the first Q network."""

from gnnpolicy.losses.ppo_loss import clip_ppo_loss
from gnnpolicy.losses.td3_loss import FirstCriticTD3Loss

__all__ = ["clip_ppo_loss", "FirstCriticTD3Loss"]
