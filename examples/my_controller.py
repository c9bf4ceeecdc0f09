"""A controller of your own in dolc-bench (docs/your_method.md): PD-type ILC with a phase lead.

    dolc-bench --methods examples.my_controller:LeadILC,rlc --scenarios nominal --seeds 3 --trials 10
"""

import numpy as np

from baselines import Agent


class LeadILC(Agent):
    key = "my_lead_ilc"  # its name in the tables
    label = "PD-type ILC, u_j+1(k) = u_j(k) + Lp e_j(k+L) + Ld de_j(k+L), measured errors"
    learns = True

    def __init__(self, lp=(200.0, 50.0), ld=(10.0, 3.0), lead=5):  # N m/rad, N m s/rad, steps
        super().__init__()
        self.lp, self.ld, self.lead, self.u = np.asarray(lp), np.asarray(ld), int(lead), None

    def begin_trial(self, info):
        super().begin_trial(info)  # sets self.timing (steps per trial, control step in s)
        n = self.timing.steps_per_trial
        self.u = np.zeros((n, 2)) if self.u is None else self.u  # feed-forward per step (N m)
        self.seen = np.zeros((n + 1, 4))  # measured e, de (rad, rad/s) at the start of every step

    def act(self, obs, info):
        self.seen[self.step_index] = obs[:4]
        self.step_index += 1
        return self.u[self.step_index - 1]

    def end_trial(self, obs, info):
        self.seen[-1] = obs[:4]
        ahead = np.vstack([self.seen[1 + self.lead:], np.repeat(self.seen[-1:], self.lead, axis=0)])
        self.u = self.u + self.lp * ahead[:, :2] + self.ld * ahead[:, 2:]  # once per trial
        super().end_trial(obs, info)
