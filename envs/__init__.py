"""The task environments of MLSH: Moving Bandits, Key-Door and Four Rooms (the paper's and a uniform-goal
variant; 2D, pymunk and a grid), and the Ant and Humanoid tasks (3D, MuJoCo: the ``mujoco`` extra).

Importing ``mlsh_envs`` registers every gymnasium id (the 2D ones with a natively vectorised
``vector_entry_point`` with same-step autoreset) and exports ``TASKS``, the task distributions by
name. All entry points are strings, so it imports neither torch/jax nor pymunk nor mujoco: pymunk
loads when a point-world env is built, mujoco when a 3D env is.
"""
from __future__ import annotations

import gymnasium as gym

from mlsh_envs.ant import AntBanditsTasks, AntMazeTasks, AntObstacleTasks, AntTwowalkTasks
from mlsh_envs.four_rooms import FourRoomsTasks, FourRoomsUniformTasks
from mlsh_envs.humanoid import HumanoidCombinationTasks, HumanoidWalkCrawlTasks
from mlsh_envs.key_door import KeyDoorTasks
from mlsh_envs.moving_bandits import MovingBanditsTasks

_ENVS = {
    "mlsh/MovingBandits-v0": ("mlsh_envs.moving_bandits", "MovingBandits", 50),
    "mlsh/KeyDoor-v0": ("mlsh_envs.key_door", "KeyDoor", 100),
    "mlsh/FourRooms-v0": ("mlsh_envs.four_rooms", "FourRooms", 100),
    "mlsh/FourRoomsUniform-v0": ("mlsh_envs.four_rooms", "FourRoomsUniform", 100),
}

for _id, (_module, _name, _steps) in _ENVS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=f"{_module}:{_name}Env", vector_entry_point=f"{_module}:{_name}VectorEnv",
                     max_episode_steps=_steps)

TASKS = {cls.name: cls for cls in (MovingBanditsTasks, KeyDoorTasks, FourRoomsTasks, FourRoomsUniformTasks,
                                   AntTwowalkTasks, AntBanditsTasks, AntMazeTasks, AntObstacleTasks,
                                   HumanoidWalkCrawlTasks, HumanoidCombinationTasks)}

__all__ = ["TASKS", "AntBanditsTasks", "AntMazeTasks", "AntObstacleTasks", "AntTwowalkTasks", "FourRoomsTasks",
           "FourRoomsUniformTasks", "HumanoidCombinationTasks", "HumanoidWalkCrawlTasks", "KeyDoorTasks",
           "MovingBanditsTasks"]
