# CrossQ residual policy over feedback + DOB, in rl-baselines3-zoo's format (see train/config.py):
#   python -m rl_zoo3.train --algo crossq --env dolc_gym/TwoLinkDOB-v0 --gym-packages dolc_gym \
#       --conf-file train/hyperparams/crossq.yml
#   python -m train.residual --algo crossq [--variant hybrid] [--override key=value ...]
# Chosen values and why: transferred from the SAC search (docs/tuning_history.md) where the semantics match (gamma,
# learning rate, exploration, actor size); CrossQ's own design otherwise: no target networks, batch
# (re)normalisation, update-to-data ratio 1, policy delay 3, a wide critic (sb3-contrib's default 1024).
# Not searched (compute budget): check with train/search.py --algo crossq.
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
        initial_std: 0.041    # as SAC: initial exploration std, fraction of the scale (2 N m, 0.6 N m)
        warmup: policy        # learning_starts acts with the policy (base + its small noise), not uniform
  learning_rate: 1.76e-3      # as SAC (searched)
  buffer_size: 1000000        # never full: a 20-trial run stores 4000 transitions
  learning_starts: 200        # one warm-up trial (the base plus small noise) before the first update
  batch_size: 256
  gamma: 0.9                  # as SAC: horizon ~10 steps = 0.1 s, the compensated loop's settling time
  train_freq: 1
  gradient_steps: 1           # CrossQ is designed for UTD 1 (no target networks)
  policy_delay: 3             # CrossQ's default
  ent_coef: auto_1.0          # as SAC: initial entropy coefficient 1 (searched)
  policy_kwargs:
    net_arch: {pi: [256, 256, 256], qf: [1024, 1024]}   # actor as the SAC search; CrossQ's wide critic
# The hybrid (`--variant hybrid`, bench method `crossq_hybrid`): the residual on top of the paper's learning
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
