"""Flat and option agents from the literature, outside the MLSH protocol: tabular Option-Critic
(Bacon et al. 2017) and Actor-Critic, for one-hot (tabular) observations such as Four Rooms'."""
