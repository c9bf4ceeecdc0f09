# TD3 residual policy over feedback + DOB, in rl-baselines3-zoo's format (see train/config.py):
#   python -m rl_zoo3.train --algo td3 --env dolc_gym/TwoLinkDOB-v0 --gym-packages dolc_gym \
#       --conf-file train/hyperparams/td3.yml
#   python -m train.residual --algo td3 [--variant hybrid] [--override key=value ...]
# Chosen values and why: transferred from the SAC search (docs/tuning_history.md) where the semantics match (gamma,
# update-to-data ratio, network size); TD3 explores with Gaussian action noise instead of an entropy
# bonus: std 0.1 of the scale (5 N m, 1.5 N m), about where SAC's tuned std settles. Not searched.
dolc_gym/TwoLinkDOB-v0:
  n_timesteps: 4000           # 20 trials of 200 agent steps (T = 2 s at 100 Hz): the race's budget
  policy: MlpPolicy
  normalize: false            # fixed, documented observation scales (train.wrappers.OBS_SCALE)
  n_envs: 1
  env_kwargs:
    frame_skip: 10            # RL at 100 Hz (10 ms); feedback + DOB stay at 1 kHz
    scenario: nominal
  env_wrapper:
    - train.wrappers.zoo_residual_wrapper:
        residual_scale_nm: [50.0, 15.0]   # covers the inverse dynamics' peaks (45.4, 12.2) N m
        include_reference: true
        normalize_obs: true
        reward_scale: 0.01
        base: {agent: ZeroFeedforward, kwargs: {}}   # feedback + DOB only: the pure residual
  callback:
    - train.warmup.ResidualStart:
        zero_init: true       # the deterministic policy starts as the base exactly
        initial_std: null     # TD3 explores with the action noise below
        warmup: policy        # learning_starts acts with the policy (zero residual + the action noise)
  noise_type: normal
  noise_std: 0.1
  learning_rate: 1.0e-3       # SB3's default
  buffer_size: 1000000
  learning_starts: 200        # one warm-up trial (the base plus the action noise) before the first update
  batch_size: 256
  tau: 0.005
  gamma: 0.9                  # as SAC (search): 0.1 s, the settling time of the compensated loop
  train_freq: 1
  gradient_steps: 2           # as SAC (search)
  policy_kwargs:
    net_arch: [256, 256, 256] # as SAC (search)
# The hybrid (`--variant hybrid`, bench method `td3_hybrid`): the residual on top of the paper's learning
# controller as in sac.yml's hybrid, within the hardware protocol (one execution per trial): the base learns with the
# residual's predicted contribution separated out, the evidence gate sets the residual's authority from past
# executions; residual penalty. Measured for SAC (train/README.md); this file keeps its own network and update ratio.
hybrid:
  env_wrapper:
    - train.wrappers.zoo_residual_wrapper:
        residual_scale_nm: [10.0, 5.0]
        base_learning: separated
        residual_penalty: 0.5     # |a|^2 weight: 0.005 per step at a = 0.1 (1 N m), the tracking reward at 0.7 mm
        residual_gate: evidence
        base: {agent: RepetitiveLearningController, kwargs: {memory_filter_hz: 20.0}}
