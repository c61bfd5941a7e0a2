"""idsrl: information-directed exploration for continuous-control reinforcement learning.

The public API: :func:`train`, :class:`Agent` (``Agent.load``, ``agent.act``,
``agent.evaluate``) and :class:`Config`.
"""

from idsrl.agent import Agent, TrainResult, train
from idsrl.config import ALGOS, Config

__all__ = ["ALGOS", "Agent", "Config", "TrainResult", "train"]
__version__ = "0.1.0"
