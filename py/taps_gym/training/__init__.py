"""The parts of RL training that :mod:`taps_gym.train` puts together (all re-exported there).

- :mod:`taps_gym.training.vecenv`: :class:`~taps_gym.training.vecenv.SuiteVecEnv`, a suite
  as one SB3 ``VecEnv``, and the reward scaling;
- :mod:`taps_gym.training.config`: the rl-baselines3-zoo style hyperparameter files and
  the model they build;
- :mod:`taps_gym.training.callbacks`: checkpoints and the periodic evaluation against MPC.
"""
