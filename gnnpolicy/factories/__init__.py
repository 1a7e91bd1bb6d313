"""Env factories: a Gymnasium MuJoCo env id to a batched TorchRL env with graph observations.

* :mod:`gnnpolicy.factories.graph_env`: :func:`make_env` (one robot) and :func:`make_graph`.
* :mod:`gnnpolicy.factories.mixed_env`: :func:`make_mixed_env`, robots of several sizes stepped
  as one padded batch.
"""

from gnnpolicy.factories.graph_env import GraphEnv, make_env, make_graph
from gnnpolicy.factories.mixed_env import MIXED_NORM_MODES, MixedGraphEnv, SharedNormalizer, make_mixed_env

__all__ = ["GraphEnv", "make_env", "make_graph", "MIXED_NORM_MODES", "MixedGraphEnv", "SharedNormalizer", "make_mixed_env"]
