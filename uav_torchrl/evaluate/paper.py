"""The paper's Section 4 numbers, as printed in its text and tables (rates in [0, 1]).

Figures 10-12 give no table: only the values their text states are here (``SWEEP_TEXT``);
every other point of those figures is left empty in the report.
"""

from __future__ import annotations

__all__ = ["TABLE1", "TABLE2", "SWEEP_TEXT", "TABLE3", "PAPER_AGENTS"]

#: The three agents of the paper, under this project's experiment names.
PAPER_AGENTS = ("robust_ddpg", "ddpg", "dqn")

#: Table 1: hit, crash, lost per stage.
TABLE1 = {
    "dqn": {"learning": {"hit": 0.824, "crash": 0.151, "lost": 0.025},
            "exploiting": {"hit": 0.702, "crash": 0.221, "lost": 0.077}},
    "ddpg": {"learning": {"hit": 0.887, "crash": 0.098, "lost": 0.015},
             "exploiting": {"hit": 0.789, "crash": 0.179, "lost": 0.032}},
    "robust_ddpg": {"learning": {"hit": 0.926, "crash": 0.068, "lost": 0.006},
                    "exploiting": {"hit": 0.910, "crash": 0.074, "lost": 0.016}},
}

#: Table 2 (and Figure 8's caption): every agent hits the target.
TABLE2 = {
    "dqn": {"flight_time_s": 22.2, "path_length_m": 463.2, "outcome": "hit"},
    "ddpg": {"flight_time_s": 15.1, "path_length_m": 651.1, "outcome": "hit"},
    "robust_ddpg": {"flight_time_s": 11.4, "path_length_m": 443.5, "outcome": "hit"},
}

#: Hit rates that Section 4.4's text states for Figures 10-12: ``[sweep][value][agent]``.
SWEEP_TEXT = {
    "density": {0.5: {"robust_ddpg": 0.610, "dqn": 0.229, "ddpg": 0.308}},
    "moving": {0.0: {"dqn": 0.887, "ddpg": 0.901},
               1.0: {"robust_ddpg": 0.660, "dqn": 0.284, "ddpg": 0.417}},
    "noise": {0.0: {"robust_ddpg": 0.937}, 30.0: {"robust_ddpg": 0.741}},
}

#: Table 3: Friedman p-values, data sets 1-3 = Figures 10-12. Pair keys name the agents tested.
TABLE3 = {
    "density": {"robust_ddpg,ddpg": 0.0016, "robust_ddpg,dqn": 0.0016,
                "robust_ddpg,ddpg,dqn": 4.5400e-05},
    "moving": {"robust_ddpg,ddpg": 9.1112e-04, "robust_ddpg,dqn": 9.1112e-04,
               "robust_ddpg,ddpg,dqn": 1.6702e-05},
    "noise": {"robust_ddpg,ddpg": 0.0082, "robust_ddpg,dqn": 0.0082,
              "robust_ddpg,ddpg,dqn": 9.1188e-04},
}
