"""idsrl: information-directed exploration for continuous-control reinforcement learning.

The public API: :func:`train`, :func:`train_seeds` (several seeds in one process),
:class:`Agent` (``Agent.load``, ``agent.act``, ``agent.evaluate``) and :class:`Config`.
"""

from idsrl.agent import Agent, TrainResult, train, train_seeds
from idsrl.algo.config import ALGOS, Config

__all__ = ["ALGOS", "Agent", "Config", "TrainResult", "train", "train_seeds"]
__version__ = "0.1.0"
