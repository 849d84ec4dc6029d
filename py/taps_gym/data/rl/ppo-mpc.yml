# MPC-distilled PPO policy (`taps distill`; read by taps_gym.distill). The taps_gym/FullCar-v0
# section builds the PPO model and the suite VecEnv as in `taps train --algo ppo` (and is what
# `taps train --algo ppo --config py/taps_gym/data/rl/ppo-mpc.yml --init DIR` fine-tunes with);
# the `distill` section drives BC + DAgger (keys and meaning: taps_gym.distill.DISTILL_DEFAULTS).
taps_gym/FullCar-v0:
  n_envs: 22                     # 2 cars per scenario of the 11-case paper suite
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: "dict(norm_obs=True, norm_reward=True, gamma=0.99)"
  env_kwargs: "dict(duration=5.0, reward_scale=1e-3, preview_steps=20)"
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3e-5        # fine-tuning from distilled weights: 10x below ppo.yml
  clip_range: 0.1
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[64, 64]), log_std_init=-3.0, activation_fn=nn.Tanh)"
distill:
  expert_steps: 1000             # 22 cars x 1000 steps of MPC driving (2 episodes of 5 s each)
  expert_noise: 0.05             # N(0, 0.05^2) on the executed expert action
  rounds: 4                      # DAgger rounds
  round_steps: 500               # vector steps per round
  beta: 0.5                      # P(expert acts) in round 1, halved each round
  beta_decay: 0.5
  epochs: 30                     # BC epochs on the expert data
  round_epochs: 15               # epochs on the aggregate after each round
  batch_size: 256
  learning_rate: 1.0e-3
  scenario_weight: true          # every scenario weighs the same in the MSE
