"""The 2D task environments of MLSH: Moving Bandits, Key-Door, Four Rooms (the paper's and a uniform-goal variant).

Importing ``envs`` registers the gymnasium ids (each with a natively vectorised
``vector_entry_point`` with same-step autoreset) and exports ``TASKS``, the task distributions by
name. It imports neither torch/jax nor pymunk (pymunk is loaded when a point-world env is built).
"""
from __future__ import annotations

import gymnasium as gym

from mlsh_envs.four_rooms import FourRoomsTasks, FourRoomsUniformTasks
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

TASKS = {"moving_bandits": MovingBanditsTasks, "key_door": KeyDoorTasks, "four_rooms": FourRoomsTasks,
         "four_rooms_uniform": FourRoomsUniformTasks}

__all__ = ["TASKS", "FourRoomsTasks", "FourRoomsUniformTasks", "KeyDoorTasks", "MovingBanditsTasks"]
