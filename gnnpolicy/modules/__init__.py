"""Actor and critic builders for TorchRL's losses: PPO's (stochastic actor, state value) and TD3's
(deterministic actor, Q value), and the reaching tasks' CNN-GN and its baselines. Each module's
``__all__`` is exported here."""

from gnnpolicy.modules import actor_critic, cnn_gn, deterministic, mixed_ggnn
from gnnpolicy.modules.actor_critic import *  # noqa: F401,F403
from gnnpolicy.modules.cnn_gn import *  # noqa: F401,F403
from gnnpolicy.modules.deterministic import *  # noqa: F401,F403
from gnnpolicy.modules.mixed_ggnn import *  # noqa: F401,F403

__all__ = [*actor_critic.__all__, *mixed_ggnn.__all__, *cnn_gn.__all__, *deterministic.__all__]
