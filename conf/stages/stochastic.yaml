# @package stages.stochastic
# Stochastic robustness (beyond the paper; docs/method.md, 'Stochastic robustness'): the
# expected steps before a fall under random action noise, policy-free, at each level.
# Add it to a run with +stages=stochastic; override e.g. stages.stochastic.noise=gaussian.
# noise: uniform (levels = half-width of the noise box, as robust.eta_deg) | gaussian
# (levels = standard deviation), in the action axes' units (one value per axis: a list);
# horizon: values at or beyond it are reported as the horizon (capped).
target: pipeline.stochastic_store:StochasticStage
noise: uniform
levels: [0, 2.5, 5, 7.5, 10, 12.5, 15, 17.5, 20]
horizon: 10000
