# The robust policy (beyond the paper; enabled=false): per state the action that tolerates
# the most action noise under the invariant guarantee, exported as robust_policy.npz with a
# numpy-only evaluator (robust_policy.py) in the run directory, and checked in closed loop:
# `starts` (200) continuous starts in S_R x `steps` (50) steps under random noise within the
# guarantee (no fall may occur), and at `beyond_nodes` ([1, 2]) action nodes above the
# threshold (falls counted); seed (0). Schema: pipeline/stages/policy/config.py
defaults:
  - policy_schema
  - _self_
