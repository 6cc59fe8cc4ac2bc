"""The bifurcation stage (paper §II-B, Fig. 2): the fixed points of the passive map and their
basins (:mod:`.algorithm`), as column-block tasks into a cached store (:mod:`.store`), the
diagram (:mod:`.figure`), its config (:mod:`.config`) and its entry in
:mod:`pipeline.config.registry` (:mod:`.stage`)."""
