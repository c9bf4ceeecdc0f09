"""Named configurations of ``dolc-bench`` (``--preset NAME``); explicit flags override their entries.

Each preset is a dict of command-line settings: ``methods`` (comma list of NAME or NAME@RATE),
``tasks``, ``scenarios``, ``seeds`` (a count), ``trials``, ``name`` (results folder) and a ``doc`` line
that ``dolc-bench --list`` prints.
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS"]

PRESETS: dict[str, dict[str, Any]] = {
    "default": {"doc": "the default comparison (the same as no preset)"},
    "long": {"doc": "300 trials of the default methods: long-term stability", "trials": 300, "name": "long"},
    # The race: the strongest online RL residual (tqc.yml), the hardware-legal hybrid (sac.yml: hybrid) and PPO
    # beside the learning controller (filtered and not, at 1 kHz and at the RL rate) and the ILC baselines, executed
    # RMS at trials 1/5/20 over 10 seeds of nominal; the replay hybrid (sac.yml: hybrid_replay) as a sim row with
    # its executions counted. Wall time: train/README.md.
    "race": {"doc": "RL at its best vs the learning controller and ILC: nominal, 10 seeds, 20 trials, hardware "
                    "protocol (the replay hybrid as a sim row)",
             "methods": "fb_dob,rlc,rlc@100Hz,rlc_filtered,rlc_filtered@100Hz,ilc_pd_q,ilc_norm_opt,"
                        "ppo_residual,tqc_residual,sac_hybrid,sac_hybrid_replay",
             "scenarios": "nominal", "seeds": 10, "trials": 20, "name": "race"},
    # The longer run: three scenarios and trial 100; one seed (TQC costs ~13 s per trial here, the hybrid ~3 s: 51 min
    # measured on 2 cores, train/README.md); --seeds 10 for intervals (~8 h).
    # The task suite: every reference family under nominal, a repeating plant change and references that change
    # every trial, for the learning controllers and ILC (docs/tasks.md); suite_rl adds the strongest RL methods.
    "suite": {"doc": "every task x nominal, payload+coulomb, reference_shift; the non-RL methods; 10 seeds, "
                     "20 trials (docs/tasks.md)",
              "methods": "fb_dob,rlc,rlc_filtered,ilc_d,ilc_pd_q,ilc_norm_opt,ilc_gradient,ilc_constrained,ilc_datadriven",
              "tasks": "circle,figure8,rose,pick_place,joint_multisine",
              "scenarios": "nominal,payload+coulomb,reference_shift", "seeds": 10, "trials": 20, "name": "suite"},
    "suite_rl": {"doc": "the suite with the online PPO residual and the SAC hybrid beside the non-RL methods; "
                        "3 seeds (docs/tasks.md)",
                 "methods": "fb_dob,rlc,rlc_filtered,ilc_d,ilc_pd_q,ilc_norm_opt,ilc_gradient,ilc_constrained,"
                            "ilc_datadriven,ppo_residual,sac_hybrid",
                 "tasks": "circle,figure8,rose,pick_place,joint_multisine",
                 "scenarios": "nominal,payload+coulomb,reference_shift", "seeds": 3, "trials": 20,
                 "name": "suite_rl"},
    # Held-out tasks (issue 21 item 3): a frozen residual (--pretrained RUN_DIR, trained on other tasks) at trial 1
    # on every task beside the learners starting from an empty memory there (docs/heldout.md).
    "heldout": {"doc": "a frozen residual (--pretrained RUN_DIR) on every task vs the learners from an empty memory; "
                       "nominal, 5 seeds, 5 trials (docs/heldout.md)",
                "methods": "fb_dob,rlc,ilc_pd_q,ilc_norm_opt,pretrained",
                "tasks": "circle,figure8,rose,pick_place,joint_multisine", "scenarios": "nominal", "seeds": 5,
                "trials": 5, "name": "heldout"},
    "race_long": {"doc": "the race on nominal, payload+coulomb and nonrepeating+sensor_noise, 100 trials, 1 seed "
                         "(51 min on 2 cores)",
                  "methods": "fb_dob,rlc,rlc@100Hz,rlc_filtered,rlc_filtered@100Hz,ilc_pd_q,ilc_norm_opt,"
                             "ppo_residual,tqc_residual,sac_hybrid",
                  "scenarios": "nominal,payload+coulomb,nonrepeating+sensor_noise", "seeds": 1, "trials": 100,
                  "name": "race_long"},
}
