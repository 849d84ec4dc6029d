# PPO on taps_gym/FullCar-v0 (rl-baselines3-zoo format; read by `taps train --algo ppo`).
# 232-dim scaled observation (state, 20-step reference and road preview), 4 actuator demands in [-1, 1].
# `env_kwargs` go to taps_gym.train.SuiteVecEnv: 5 s training episodes, reward x 1e-3 (see train.py).
taps_gym/FullCar-v0:
  n_envs: 22                     # 2 cars per scenario of the 11-case paper suite
  n_timesteps: !!float 4e6
  policy: 'MlpPolicy'
  normalize: "dict(norm_obs=True, norm_reward=True, gamma=0.99)"
  env_kwargs: "dict(duration=5.0, reward_scale=1e-3, preview_steps=20)"
  n_steps: 256                   # 22 x 256 = 5632 steps per update
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-1.0, activation_fn=nn.Tanh)"
