# PPO residual policy over feedback + DOB, in rl-baselines3-zoo's format (see train/config.py):
#   python -m rl_zoo3.train --algo ppo --env dolc_gym/TwoLinkDOB-v0 --gym-packages dolc_gym \
#       --conf-file train/hyperparams/ppo.yml
# Main entry: the earlier single-env tuning (docs/tuning_history.md, "ppo.yml"); not searched here (PPO is the
# many-arms learner, the `many_arms` variant below). gSDE: `use_sde: true` (with `sde_sample_freq`).
dolc_gym/TwoLinkDOB-v0:
  n_timesteps: 100000         # 500 trials of 200 agent steps (T = 2 s at 100 Hz)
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
        initial_std: null     # PPO: policy_kwargs.log_std_init below
  learning_rate: 1.0e-3
  n_steps: 400                # 2 trials per rollout (per env)
  batch_size: 100
  n_epochs: 10
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch: [64, 64]
    log_std_init: -1.0
# The hybrid (`--variant hybrid`, bench method `ppo_hybrid`): the residual on top of the paper's learning
# controller as in sac.yml's hybrid, within the hardware protocol (one execution per trial): the base learns with the
# residual's predicted contribution separated out, the evidence gate sets the residual's authority from past
# executions; residual penalty. Measured for SAC (train/README.md); this file keeps its own network and update ratio.
hybrid:
  env_wrapper:
    - train.wrappers.zoo_residual_wrapper:
        residual_scale_nm: [10.0, 5.0]
        base_learning: separated
        residual_penalty: 0.5
        residual_gate: evidence
        base: {agent: RepetitiveLearningController, kwargs: {memory_filter_hz: 20.0}}
# Many arms: 64 arms of the native vector env in one compiled pass (`--variant many_arms`, train/native_vec.py),
# arm i playing the trials of seed + i; the budget counts the trials of all arms.
many_arms:
  n_timesteps: 409600         # 2048 trials' worth: 64 arms x 32 trials
  native_arms: 64
  n_steps: 50                 # a quarter trial per arm per rollout: 3200 samples, 4 updates per trial round
  batch_size: 400
  n_epochs: 10
  learning_rate: 3.0e-4
  policy_kwargs:
    net_arch: [64, 64]
    log_std_init: -2.0        # std 0.14 of the scale (7 N m): 64 arms average the gradient noise
