# TD3 on taps_gym/FullCar-v0 (rl-baselines3-zoo format; read by `taps train --algo td3`).
# 232-dim scaled observation (state, 20-step reference and road preview), 4 actuator demands in [-1, 1].
# `env_kwargs` go to taps_gym.train.SuiteVecEnv: 5 s training episodes, reward x 1e-3 (see train.py).
taps_gym/FullCar-v0:
  n_envs: 11                     # one car per scenario of the 11-case paper suite
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  normalize: false
  env_kwargs: "dict(duration=5.0, reward_scale=1e-3, preview_steps=20)"
  learning_rate: !!float 1e-3
  buffer_size: 300000
  learning_starts: 5000
  batch_size: 256
  tau: 0.005
  gamma: 0.99
  train_freq: 1                  # every vector step (11 transitions) ...
  gradient_steps: 4              # ... 4 gradient steps (the actor every 2nd: policy_delay)
  policy_delay: 2
  target_policy_noise: 0.1
  target_noise_clip: 0.3
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[64, 64])"
