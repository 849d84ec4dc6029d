# MPC-distilled SAC policy (`taps distill --algo sac`; read by taps_gym.distill). The taps_gym/FullCar-v0
# section builds the SAC model and the suite VecEnv as in `taps train --algo sac` (and is what
# `taps train --algo sac --config py/taps_gym/data/rl/sac-mpc.yml --init DIR` fine-tunes with);
# the `distill` section drives BC + DAgger of the actor (keys: taps_gym.distill.DISTILL_DEFAULTS).
taps_gym/FullCar-v0:
  n_envs: 22                     # 2 cars per scenario of the 11-case paper suite
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: "dict(norm_obs=True, norm_reward=False)"   # the distilled, frozen observation statistics
  env_kwargs: "dict(duration=5.0, reward_scale=1e-3, preview_steps=20)"
  learning_rate: !!float 1e-4    # fine-tuning: 10x below sac.yml
  buffer_size: 200000
  learning_starts: 0             # no random-action warm-up: the distilled actor drives from the start
  batch_size: 256
  tau: 0.01
  gamma: 0.99
  train_freq: 1
  gradient_steps: 2
  ent_coef: !!float 1e-5         # fixed and small: the distilled actor explores with std 0.05 (log_std -3)
  actor_warmup: 20000            # env steps with the actor frozen while the critics learn
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], qf=[128, 128]))"
distill:
  expert_steps: 1000
  expert_noise: 0.05
  rounds: 4
  round_steps: 500
  beta: 0.5
  beta_decay: 0.5
  epochs: 30
  round_epochs: 15
  batch_size: 256
  learning_rate: 1.0e-3
  scenario_weight: true
  log_std: -3.0                  # the actor's log-std output, a constant (BC trains only the mean)
