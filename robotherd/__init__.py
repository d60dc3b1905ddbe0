"""robotherd: herd a robot swarm to a target distribution with a learned leader.

Importing the package registers the Gymnasium environment ``robotherd/Herding-v0``.
"""

import gymnasium

__version__ = "0.1.0"
__all__ = ["ENV_ID", "__version__"]

ENV_ID = "robotherd/Herding-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="robotherd.env:HerdingEnv", max_episode_steps=5000)
