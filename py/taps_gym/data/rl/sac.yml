# SAC on taps_gym/FullCar-v0 (rl-baselines3-zoo format; read by `taps train --algo sac`).
# 232-dim scaled observation (state, 20-step reference and road preview), 4 actuator demands in [-1, 1].
# `env_kwargs` go to taps_gym.train.SuiteVecEnv: 5 s training episodes, reward x 1e-3 (see train.py).
taps_gym/FullCar-v0:
  n_envs: 11                     # one car per scenario of the 11-case paper suite
  n_timesteps: !!float 2.5e5
  policy: 'MlpPolicy'
  normalize: false
  env_kwargs: "dict(duration=5.0, reward_scale=1e-3, preview_steps=20)"
  learning_rate: !!float 1e-3
  buffer_size: 250000           # holds the whole run
  learning_starts: 5000
  batch_size: 256
  tau: 0.01
  gamma: 0.99
  train_freq: 1                  # every vector step (11 transitions) ...
  gradient_steps: 4              # ... 4 gradient steps
  ent_coef: 'auto_0.1'
  policy_kwargs: "dict(net_arch=[64, 64])"
