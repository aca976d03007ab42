# The policy each learned method runs by default, per scenario: `orr-nav run`, `orr-nav
# evaluate --methods orr` and the Drake factories without a policy argument use these
# (orr_drake.paths.shipped_policy). Paths are relative to models/. A method and scenario
# not listed here use models/<method>_<scenario>/policy.pt; those folders keep the DAgger
# warm starts the long runs began from (models/README.md).
#
# Each run folder holds metadata.json (steps, seed, wall time, commit, command) and RUN.md.
orr:
  indoor_dynamic: runs/orr_indoor_dynamic_kick_floor/policy.pt                  # 1,000,448 PPO steps
  outdoor_semistructured: runs/orr_outdoor_semistructured_kick_floor/policy.pt  # 1,000,448 PPO steps
no_orr:
  indoor_dynamic: runs/no_orr_indoor_dynamic_kick_floor/policy.pt
  outdoor_semistructured: runs/no_orr_outdoor_semistructured_kick_floor/policy.pt
ppo:
  indoor_dynamic: runs/ppo_indoor_dynamic_kick_floor/policy.pt
  outdoor_semistructured: runs/ppo_outdoor_semistructured_kick_floor/policy.pt
dqn_slam:
  indoor_dynamic: runs/dqn_slam_indoor_dynamic_1m/policy.pt                     # 1,000,000 DQN steps
  outdoor_semistructured: runs/dqn_slam_outdoor_semistructured_1m/policy.pt     # 1,000,000 DQN steps
