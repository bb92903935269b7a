"""The paper's published numbers that the code uses, typed once.

Table II of the paper: the trajectory predictors' RRMSE (%) at 50-90 % observation. The LSTM's
testing row is also the paper's eps_t(x) (the ``rrmse`` mapping) where no trajectory stage ran.
"""

from __future__ import annotations

RRMSE_OBSERVATION_PCT = (50, 60, 70, 80, 90)
RRMSE_PCT = {
    "lstm": {"train": [10.66, 9.37, 6.61, 4.24, 1.99], "test": [10.93, 9.84, 7.48, 4.93, 2.42]},
    "cnn": {"train": [11.04, 9.49, 6.94, 5.01, 1.93], "test": [11.08, 9.91, 7.68, 5.30, 2.50]},
}
# eps_t at RRMSE_OBSERVATION_PCT: the LSTM's testing RRMSE as a fraction
LSTM_EPS_T = tuple(pct / 100 for pct in RRMSE_PCT["lstm"]["test"])
