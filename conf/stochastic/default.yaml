# Stochastic robustness (beyond the paper; docs/method.md, 'Stochastic robustness'): the
# expected steps before a fall under random action noise, policy-free, at each level.
# enabled (false), noise (uniform: levels are half-widths of the noise box, as
# robust.eta; gaussian: standard deviations), levels (0, 2.5, ..., 20, in the action
# axes' units; a list per level for several action axes), horizon (10000 steps: values at or
# beyond it are reported as the horizon). Schema: pipeline/stages/stochastic/config.py
defaults:
  - stochastic_schema
  - _self_
