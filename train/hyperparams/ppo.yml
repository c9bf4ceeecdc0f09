# PPO residual policy. `default` applies to every scenario; a scenario entry (the exact
# --scenario spec) overrides it key by key. See train/config.py for the format.
default:
  env:
    frame_skip: 10            # RL at 100 Hz (10 ms); feedback + DOB stay at 1 kHz
  wrapper:
    residual_scale_nm: [50.0, 15.0]
    include_reference: true
    normalize_obs: true
    reward_scale: 0.01
  rlc: {}
  n_envs: 1
  zero_init: true
  policy: MlpPolicy
  learning_rate: 1.0e-3
  n_steps: 400                # 2 trials per rollout (per env)
  batch_size: 100
  n_epochs: 10
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  # --base rlc (the hybrid): the learning controller supplies the inverse dynamics (peaks
  # ~(45, 12) N m), the residual only corrects what it has not learnt yet, and the memory filter
  # keeps the controller from integrating the residual's exploration noise into its memory
  # (unfiltered, it drifts after ~20 trials at 100 Hz: 7 mm at trial 100, filtered 0.08 mm).
  base_rlc:
    wrapper:
      residual_scale_nm: [10.0, 5.0]
    rlc:
      memory_filter_hz: 20.0
  policy_kwargs:
    net_arch: [64, 64]
    log_std_init: -1.0
nominal: {}
