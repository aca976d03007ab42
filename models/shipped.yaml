# The policy each learned method runs by default, per scenario: `orr-nav run`, `orr-nav
# evaluate --methods orr` and the Drake factories without a policy argument use these
# (orr_drake.paths.shipped_policy). Paths are relative to models/. A method and scenario
# not listed here use models/<method>_<scenario>/policy.pt; those folders keep the DAgger
# warm starts the long runs began from (models/README.md).
#
# Each run folder holds metadata.json (steps, seed, wall time, commit, command) and RUN.md; a
# selected checkpoint's selected.json beside it says what it is.
orr:
  # The near-encoding runs (docs/results/scan_encoding/), each at the checkpoint its validation
  # curve selects (curve*/selected.json: the rule, the steps, the training wall and the run's
  # seed, command and commit); every run trained for 1,000,448 PPO steps.
  indoor_dynamic: runs/orr_near1_indoor_dynamic_kick_floor/curve_orr_raw/selected_policy.pt                  # 608,256 PPO steps
  outdoor_semistructured: runs/orr_near1_outdoor_semistructured_kick_floor/curve_orr_raw/selected_policy.pt  # 204,800 PPO steps
no_orr:
  indoor_dynamic: runs/no_orr_near1_indoor_dynamic_kick_floor/curve/selected_policy.pt                       # 1,000,448 PPO steps
  outdoor_semistructured: runs/no_orr_near1_outdoor_semistructured_kick_floor/curve/selected_policy.pt       # 409,600 PPO steps
ppo:
  indoor_dynamic: runs/ppo_near1_indoor_dynamic_kick_floor/curve/selected_policy.pt                          # 501,760 PPO steps
  outdoor_semistructured: runs/ppo_near1_outdoor_semistructured_kick_floor/curve/selected_policy.pt          # 808,960 PPO steps
dqn_slam:
  indoor_dynamic: runs/dqn_slam_indoor_dynamic_1m/policy.pt                     # 1,000,000 DQN steps
  outdoor_semistructured: runs/dqn_slam_outdoor_semistructured_1m/policy.pt     # 1,000,000 DQN steps
