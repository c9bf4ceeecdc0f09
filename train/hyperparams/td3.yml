# TD3 residual policy. `default` applies to every scenario; a scenario entry (the exact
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
  buffer_size: 1000000
  learning_starts: 200
  batch_size: 256
  tau: 0.005
  gamma: 0.95
  train_freq: 1
  gradient_steps: 2           # 2 updates per 10 ms step: ~55 s for 20 trials on 2 cores
  noise_type: normal
  noise_std: 0.1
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
    net_arch: [128, 128]
nominal: {}
