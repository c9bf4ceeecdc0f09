# CrossQ residual policy over feedback + DOB, in rl-baselines3-zoo's format (see train/config.py):
#   python -m rl_zoo3.train --algo crossq --env dolc_gym/TwoLinkDOB-v0 --gym-packages dolc_gym \
#       --conf-file train/hyperparams/crossq.yml
dolc_gym/TwoLinkDOB-v0:
  n_timesteps: 4000           # 20 trials of 200 agent steps (T = 2 s at 100 Hz)
  policy: MlpPolicy
  normalize: false            # fixed, documented observation scales (train.wrappers.OBS_SCALE)
  n_envs: 1
  env_kwargs:
    frame_skip: 10            # RL at 100 Hz (10 ms); feedback + DOB stay at 1 kHz
    scenario: nominal
  env_wrapper:
    - train.wrappers.zoo_residual_wrapper:
        residual_scale_nm: [50.0, 15.0]
        include_reference: true
        normalize_obs: true
        reward_scale: 0.01
        base: {agent: ZeroFeedforward, kwargs: {}}
  callback:
    - train.warmup.ResidualStart:
        zero_init: true
        initial_std: 0.05
        warmup: policy
  learning_rate: 1.0e-3
  buffer_size: 1000000
  learning_starts: 200
  batch_size: 256
  gamma: 0.95
  train_freq: 1
  gradient_steps: 1
  policy_delay: 3
  ent_coef: auto
  policy_kwargs:
    net_arch: {pi: [256, 256], qf: [512, 512]}
hybrid:
  env_wrapper:
    - train.wrappers.zoo_residual_wrapper:
        residual_scale_nm: [10.0, 5.0]
        base_learning: greedy
        base: {agent: RepetitiveLearningController, kwargs: {memory_filter_hz: 20.0}}
