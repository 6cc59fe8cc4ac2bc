"""The stages of a model's analysis, one folder each holding its algorithm, its store, and
where it has them its figures, report section and config: ``transition/`` (the map, dense or
edge-refined), ``viable/`` (Algorithm 1: Q_V, S_V), ``robust/`` (Algorithm 2: Q_R, S_R, the
margin and the noise threshold), and the registered stages ``bifurcation/``,
``operating_point/`` and ``stochastic/``; :mod:`.model_run` is what a stage gets of a
model's run."""
