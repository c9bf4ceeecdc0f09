# SAC residual policy over feedback + DOB, in rl-baselines3-zoo's format (see train/config.py):
#   python -m rl_zoo3.train --algo sac --env dolc_gym/TwoLinkDOB-v0 --gym-packages dolc_gym \
#       --conf-file train/hyperparams/sac.yml
#   python -m train.residual --algo sac [--variant hybrid] [--override key=value ...]
# Values chosen by the Optuna search of train/search.py (train/README.md); the search space and the result per key:
# docs/tuning_history.md, "sac.yml".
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
        initial_std: 0.041    # initial exploration std, fraction of the scale (2 N m, 0.6 N m)
        warmup: policy        # learning_starts acts with the policy (base + its small noise), not uniform
  learning_rate: 1.76e-3      # searched (docs/tuning_history.md)
  buffer_size: 1000000        # never full: a 20-trial run stores 4000 transitions
  learning_starts: 200        # one warm-up trial (the base plus small noise) before the first update
  batch_size: 256
  tau: 0.005
  gamma: 0.9                  # horizon ~10 steps = 0.1 s, the compensated loop's settling time (searched)
  train_freq: 1
  gradient_steps: 2           # update-to-data ratio (searched)
  ent_coef: auto_1.0          # initial entropy coefficient 1 (searched: smaller starts explore too little)
  policy_kwargs:
    net_arch: [256, 256, 256] # searched
# The hybrid (`--variant hybrid`, bench method `sac_hybrid`): the residual on top of the paper's learning
# controller, which supplies the bulk of the feed-forward (scale (10, 5) N m), within the hardware protocol: one
# execution per trial, no replays (docs/protocol.md). The base learns from each executed trial with the residual's
# predicted contribution separated out (base_learning: separated, train.wrappers.NominalResponse); the evidence gate
# sets the residual's authority from past executions only (train.wrappers.EVIDENCE_RULE). Measurements: train/README.md.
# How the hybrid's settings were chosen: docs/hybrid_history.md.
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
# replay is counted: 4-5 executions per reported trial. How it was chosen: docs/hybrid_history.md.
hybrid_replay:
  env_kwargs:
    protocol: sim             # its replays are privileged copies of the plant, each counted (docs/protocol.md)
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
