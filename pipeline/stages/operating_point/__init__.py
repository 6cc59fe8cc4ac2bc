"""The operating-point stage (paper §V-D, Fig. 10): the fixed-point action at one state and
noisy actions around it, root-found on the model (:mod:`.algorithm`), cached (:mod:`.store`),
fig:monokernel (:mod:`.figure`), its config (:mod:`.config`) and its entry in
:mod:`pipeline.config.registry` (:mod:`.stage`)."""
