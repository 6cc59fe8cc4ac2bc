"""The transition-map stage: the map of every grid point (:mod:`.algorithm`), edge refinement
(:mod:`.refine`), what a store holds and how its chunks are filled (:mod:`.layout`, with the
refined fill in :mod:`.refined`), the chunked, resumable store (:mod:`.store`) and the
transition-map figure (:mod:`.figure`)."""
