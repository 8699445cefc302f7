"""
Baselines on the same interface as CoolmanPPO: DGN (Jiang et al., ICLR 2020), and SB3's DQN with its exploration
counted in battles (BattleDQN).
"""

from sb3_coolman.baselines.dgn import DGN
from sb3_coolman.baselines.dgn_buffers import GroupReplayBuffer, GroupReplayBufferSamples
from sb3_coolman.baselines.dgn_policies import CnnPolicy, DGNPolicy, DGNQNetwork, MlpPolicy, RelationLayer
from sb3_coolman.baselines.dqn import BattleDQN

__all__ = [
    "DGN", "BattleDQN", "CnnPolicy", "DGNPolicy", "DGNQNetwork", "GroupReplayBuffer", "GroupReplayBufferSamples",
    "MlpPolicy", "RelationLayer",
]
