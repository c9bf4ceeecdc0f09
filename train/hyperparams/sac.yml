# SAC residual policy over feedback + DOB, in rl-baselines3-zoo's format (see train/config.py):
#   python -m rl_zoo3.train --algo sac --env dolc_gym/TwoLinkDOB-v0 --gym-packages dolc_gym \
#       --conf-file train/hyperparams/sac.yml
#   python -m train.residual --algo sac [--variant hybrid] [--override key=value ...]
# Chosen values and why: the Optuna search of train/search.py (TPE seed 0, median pruning, 20 training trials per
# setting, objective = mean greedy RMS of trials 18-20 on nominal; 9 settings, 168 training trials,
# 30 min; summary in train/README.md). Best: 1.38 mm (greedy 1.26 mm at trial 20).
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
        initial_std: 0.041    # search: initial exploration std 0.041 of the scale (2 N m, 0.6 N m)
        warmup: policy        # learning_starts acts with the policy (base + its small noise), not uniform
  learning_rate: 1.76e-3      # search: log-uniform [1e-4, 3e-3]; the best trial; <= 2e-4 learns too slowly
  buffer_size: 1000000        # never full: a 20-trial run stores 4000 transitions
  learning_starts: 200        # one warm-up trial (the base plus small noise) before the first update
  batch_size: 256
  tau: 0.005
  gamma: 0.9                  # search: {0.9, 0.95, 0.98, 0.99}; 10 steps = 0.1 s, about the settling time of
                              # the DOB-compensated loop to a torque impulse (w_n ~ 18 rad/s, zeta ~ 0.6)
  train_freq: 1
  gradient_steps: 2           # search: update-to-data ratio {1, 2, 4}; 4 doubled the wall time for no gain
                              # within 20 trials, 1 was clearly worse
  ent_coef: auto_1.0          # search: initial entropy coefficient {1, 0.1, 0.01}; smaller starts explored too
                              # little (0.01: 2.38 mm vs 1.38 mm)
  policy_kwargs:
    net_arch: [256, 256, 256] # search: {64x64, 256x256, 256x256x256}; the four best trials all 3 x 256
# The hybrid (`--variant hybrid`, bench method `sac_hybrid`): the residual on top of the paper's learning
# controller, which supplies the bulk of the feed-forward (scale (10, 5) N m), within the hardware protocol: one
# execution per trial, no replays (docs/protocol.md). The base learns from each executed trial with the residual's
# predicted contribution separated out (base_learning: separated, train.wrappers.NominalResponse); the evidence gate
# sets the residual's authority from past executions only (train.wrappers.EVIDENCE_RULE). Measurements: train/README.md.
hybrid:
  gradient_steps: 1
  policy_kwargs:
    net_arch: [256, 256]
  env_wrapper:
    - train.wrappers.zoo_residual_wrapper:
        residual_scale_nm: [10.0, 5.0]
        base_learning: separated
        residual_penalty: 0.5     # |a|^2 weight: 0.005 per step at a = 0.1 (1 N m), the tracking reward at 0.7 mm
        residual_gate: evidence
        base: {agent: RepetitiveLearningController, kwargs: {memory_filter_hz: 20.0}}
# The previous hybrid (`--variant hybrid_replay`, bench method `sac_hybrid_replay`, run under the sim protocol): the
# base learns from a replay of each trial without the residual (base_learning: alone) and the snapshot gate deploys
# whichever of {the current policy, the deployed snapshot, no residual} does best as the next trial's controller,
# judged on replays. Under sim the replays are privileged copies of the plant (same realisation and noise; on
# nominal the next trial itself: perfect foresight); under hardware each is a new execution. Either way every
# replay is counted: 4-5 executions per reported trial.
hybrid_replay:
  gradient_steps: 1
  policy_kwargs:
    net_arch: [256, 256]
  env_wrapper:
    - train.wrappers.zoo_residual_wrapper:
        residual_scale_nm: [10.0, 5.0]
        base_learning: alone
        residual_penalty: 0.5
        residual_gate: snapshot
        base: {agent: RepetitiveLearningController, kwargs: {memory_filter_hz: 20.0}}
