"""The stochastic stage (beyond the paper; docs/method.md, 'Stochastic robustness'): the
grid's Markov chain (:mod:`.markov`), the expected steps before a fall (:mod:`.mfpt`), the
viability measures (:mod:`.measure`), the Monte Carlo check on the model (:mod:`.monte_carlo`),
its store (:mod:`.store`), figures (:mod:`.figure`), report sections (:mod:`.report`), config
(:mod:`.config`) and its entry in :mod:`pipeline.config.registry` (:mod:`.stage`)."""
