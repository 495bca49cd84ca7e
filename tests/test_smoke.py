import gymnasium as gym
import numpy as np

import hybridlane  # registers the environment; walked in test_every_public_name_exists


def test_make_reset_step():
    env = gym.make("hybridlane/LaneChange-v0", scenario=1)
    obs, info = env.reset(seed=0)
    assert obs.shape == (24,) and obs.dtype == np.float32
    obs, reward, terminated, truncated, info = env.step((1, np.zeros(2)))
    assert np.isfinite(reward) and not terminated and not truncated


def test_every_public_name_exists():
    """Each module's ``__all__`` names only what the module defines (``from m import *`` works)."""
    import importlib
    import pkgutil

    for info in pkgutil.walk_packages(hybridlane.__path__, "hybridlane."):
        module = importlib.import_module(info.name)
        missing = [name for name in getattr(module, "__all__", ()) if not hasattr(module, name)]
        assert not missing, f"{info.name}.__all__ names {missing}"
